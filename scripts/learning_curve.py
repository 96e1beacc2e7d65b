"""Learning curves of a suite from the store: validation success against training steps (runs
with ``train.val_every``) and final success against demonstrations per task.

Every point is a closed-loop measurement a run logged (``val/success_mean`` at its steps, on the
validation initial states; ``success_mean`` at the end, on the split the run evaluated). Runs are
labelled by what differs between them (label ratio, demos per task, steps, any ``--set``).

Run: .venv/bin/python scripts/learning_curve.py SUITE [--out docs/learning/SUITE.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

# Run parameters that are bookkeeping, not settings: never used to tell runs apart.
_BOOKKEEPING = ("protocol.", "model.", "data.demo_file", "data.train_tasks", "eval.tasks", "peft.selected_layers")


def _settings(run) -> dict[str, str]:
    return {k: v for k, v in run.data.params.items() if not k.startswith(_BOOKKEEPING)}


def _varying(runs) -> list[str]:
    """The settings whose value differs between the runs (what a legend has to say)."""
    settings = [_settings(r) for r in runs]
    keys = sorted(set().union(*settings))
    return [k for k in keys if len({s.get(k) for s in settings}) > 1]


def _label(run, keys: list[str]) -> str:
    s = _settings(run)
    return ", ".join(f"{k}={s.get(k, '-')}" for k in keys) or "all runs alike"  # '-': older run, no such key


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from harness.api.paths import data_dir
    from harness.tracking.store import Tracker

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    tracker = Tracker(data_dir())
    runs = [r for r in tracker.finished_runs(args.suite) if r.data.tags.get("method") != "zero-shot"]
    if not runs:
        raise SystemExit(f"no finished runs of suite {args.suite} in {data_dir()}")
    out = args.out or Path("docs") / "learning" / f"{args.suite}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    varying = _varying(runs)
    common = {k: v for k, v in _settings(runs[0]).items() if k not in varying}
    shown = (
        "method.name",
        "backbone.name",
        "data.label_ratio",
        "data.demos_per_task",
        "train.steps",
        "train.schedule",
        "suite.cameras",
        "suite.arrangements",
        "eval.split",
    )
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5.2))
    fig.suptitle(f"{args.suite}; all runs: " + ", ".join(f"{k}={common[k]}" for k in shown if k in common), fontsize=8)
    lines = []
    for run in sorted(runs, key=lambda r: r.info.start_time):
        hist = sorted((m.step, m.value) for m in tracker.client.get_metric_history(run.info.run_id, "val/success_mean"))
        if hist:
            ax1.plot([s for s, _ in hist], [100 * v for _, v in hist], marker="o", label=_label(run, varying))
            lines.append(f"{_label(run, varying)}: " + ", ".join(f"{s}: {100 * v:.0f}%" for s, v in hist))
    ax1.set_xlabel("training steps")
    ax1.set_ylabel("validation success %")
    ax1.set_title(f"{args.suite}: success against training steps")
    ax1.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    by_regime: dict[str, list[tuple[int, float]]] = {}
    others = [k for k in varying if k != "data.demos_per_task"]  # one line per setting except the demos
    for run in runs:
        p = run.data.params
        by_regime.setdefault(_label(run, others), []).append(
            (int(p.get("data.demos_per_task", 0)), run.data.metrics.get("success_mean", 0.0))
        )
    for key, pts in sorted(by_regime.items()):
        pts.sort()
        ax2.plot([d for d, _ in pts], [100 * v for _, v in pts], marker="s", label=key)
        lines.append(f"{key}: " + ", ".join(f"{d} demos: {100 * v:.0f}%" for d, v in pts))
    ax2.set_xlabel("demonstrations per task")
    ax2.set_ylabel("success % (end of training)")
    ax2.set_title(f"{args.suite}: success against demonstrations")
    ax2.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
