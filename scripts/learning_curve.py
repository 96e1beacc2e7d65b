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


def _label(run) -> str:
    p, t = run.data.params, run.data.tags
    bits = [t.get("method", "?"), t.get("backbone", "?"), t.get("labels", "?"),
            f"{p.get('data.demos_per_task', '?')} demos/task"]
    if t.get("overrides", "-") != "-":
        bits.append(t["overrides"])
    return ", ".join(bits)


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from harness.paths import data_dir
    from harness.tracking import Tracker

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
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    lines = []
    for run in sorted(runs, key=lambda r: r.info.start_time):
        hist = sorted((m.step, m.value) for m in tracker.client.get_metric_history(run.info.run_id, "val/success_mean"))
        if hist:
            ax1.plot([s for s, _ in hist], [100 * v for _, v in hist], marker="o", label=_label(run))
            lines.append(f"{_label(run)}: " + ", ".join(f"{s}: {100 * v:.0f}%" for s, v in hist))
    ax1.set_xlabel("training steps")
    ax1.set_ylabel("validation success %")
    ax1.set_title(f"{args.suite}: success against training steps")
    ax1.legend(fontsize=6)
    by_regime: dict[str, list[tuple[int, float]]] = {}
    for run in runs:
        p = run.data.params
        key = f"{run.data.tags.get('labels')}, {p.get('train.steps')} steps, eval on {p.get('eval.split', 'eval')}"
        by_regime.setdefault(key, []).append((int(p.get("data.demos_per_task", 0)), run.data.metrics.get("success_mean", 0.0)))
    for key, pts in sorted(by_regime.items()):
        pts.sort()
        ax2.plot([d for d, _ in pts], [100 * v for _, v in pts], marker="s", label=key)
        lines.append(f"{key}: " + ", ".join(f"{d} demos: {100 * v:.0f}%" for d, v in pts))
    ax2.set_xlabel("demonstrations per task")
    ax2.set_ylabel("success % (end of training)")
    ax2.set_title(f"{args.suite}: success against demonstrations")
    ax2.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
