"""``harness check-plugin NAME``: the contract checks a plug-in author needs, on smoke cells.

A registered method, backbone or suite is put in its slot of a smoke cell (the others at
``supervised`` / ``openvla`` / ``dmc-reacher``) in a fresh data directory, and:

- **smoke cell**: the cell runs end to end and its MLflow run ends FINISHED with a success rate in [0, 1];
- **same seed, same result**: a second run of the same cell logs the same numbers (every metric but
  wall times, and the whole training-loss history);
- **kill and --resume**: a run interrupted (SIGINT) after its first checkpoint and resumed ends with the
  numbers of the uninterrupted run;
- **hidden actions** (a method that reads unlabelled data): with the recorded actions of every
  unlabelled trajectory replaced by noise in the demonstration cache (its checksum updated), the cell's
  numbers do not move, but for the harness's own diagnostics, which alone read those actions.

Each cell is a ``harness run`` subprocess, as a sweep runs it, so the kill is a real signal.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.api.errors import UsageError
from harness.api.registry import BACKBONES, METHODS, SUITES

KINDS = {"method": METHODS, "backbone": BACKBONES, "suite": SUITES}
SLOTS = {"method": "supervised", "backbone": "openvla", "suite": "dmc-reacher"}
# Metrics that are wall times or machine load, not results: never compared.
TIMING = re.compile(r"(time|_s$|rss|per_s|it_s|throughput)")
# Metrics computed against the hidden actions by the harness's diagnostics (they must move when the
# hidden actions do) and the expert's own statistics over every demonstration.
FROM_HIDDEN = re.compile(
    r"^pseudo/(action_error|error_|selection_|student_error|gain_|start_gain_|better_than_student)"
    r"|probe_error|action_change|expert"
)
STEPS, EVERY = 40, 20  # long enough to interrupt after a checkpoint, short enough for a check
# One episode per task and no videos: the checks compare numbers, and a check runs up to five cells.
EVAL = ("eval.episodes_per_task=1", "eval.videos_per_task=0")
CHECKS = ("same-seed", "resume", "hidden-actions")  # beside the smoke cell, which always runs


@dataclass
class Check:
    """One contract check's outcome: ``ok`` None when it does not apply to this plug-in."""

    name: str
    ok: bool | None
    detail: str


def plugin_kind(name: str, kind: str | None = None) -> str:
    """The registry ``name`` is in (``kind`` when given); a one-line error when none or several."""
    if kind is not None:
        if kind not in KINDS:
            raise UsageError(f"unknown plug-in kind {kind!r}; valid: {', '.join(KINDS)}")
        if name not in KINDS[kind]:
            raise UsageError(KINDS[kind].unknown_message(name))
        return kind
    found = [k for k, reg in KINDS.items() if name in reg]
    if not found:
        listed = "; ".join(f"{k}s: {', '.join(reg.names())}" for k, reg in KINDS.items())
        raise UsageError(f"no method, backbone or suite is registered as {name!r}; {listed}")
    if len(found) > 1:
        raise UsageError(f"{name!r} is registered as a {' and a '.join(found)}; choose one with --kind")
    return found[0]


def cell_args(name: str, kind: str, companions: dict[str, str] | None = None) -> list[str]:
    """The smoke cell's ``harness run`` arguments with the plug-in in its slot and ``companions``
    (kind -> name) in the others instead of the defaults."""
    slots = dict(SLOTS, **(companions or {}), **{kind: name})
    args = ["--method", slots["method"], "--backbone", slots["backbone"], "--suite", slots["suite"]]
    args += [
        "--profile",
        "smoke",
        "--seed",
        "0",
        "--set",
        f"train.steps={STEPS}",
        "--set",
        f"train.checkpoint_every={EVERY}",
    ]
    args += [w for setting in EVAL for w in ("--set", setting)]
    if not SUITES.get(slots["suite"]).cls().source_tasks():
        args += ["--set", "pretrain.use=false"]  # a suite without source tasks adapts from scratch
    return args


class _Cells:
    """``harness run`` subprocesses on one data directory, and what they logged."""

    def __init__(self, home: Path, args: list[str], log: Callable[[str], None]) -> None:
        self.home, self.args, self.log = home, args, log
        self.env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"HARNESS_HOME": str(home)}

    def start(self, *more: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-m", "harness.cli", "run", *self.args, *more],
            env=self.env | (env or {}),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )

    def run(self, *more: str) -> tuple[int, str]:
        proc = self.start(*more)
        _, err = proc.communicate()
        return proc.returncode, err

    def interrupted(self) -> tuple[int, str, int]:
        """A run that sends itself SIGINT right after its first checkpoint (the training loop's
        ``HARNESS_INTERRUPT_AFTER_STEP``: no race against a fast cell): (exit code, stderr, its step)."""
        started = time.time()
        proc = self.start(env={"HARNESS_INTERRUPT_AFTER_STEP": str(EVERY)})
        _, err = proc.communicate()
        return proc.returncode, err, self.checkpoint_step(started)

    def checkpoint_step(self, since: float) -> int:
        """The step of the newest readable cell checkpoint written after ``since`` (0: none)."""
        import torch

        steps = []
        for p in self.home.glob("checkpoints/*/*/last.pt"):
            try:
                if p.stat().st_mtime < since:
                    continue  # an earlier run's
                steps.append(int(torch.load(p, weights_only=True)["step"]))
            except Exception:  # being written
                pass
        return max(steps, default=0)

    def runs(self) -> list:
        from harness.tracking.store import Tracker

        t = Tracker(self.home)
        return sorted(t.client.search_runs([t.experiment_id]), key=lambda r: r.info.start_time)

    def numbers(self, run) -> dict[str, object]:
        """Every result metric of ``run`` and its training-loss history."""
        from harness.tracking.store import Tracker

        client = Tracker(self.home).client
        out: dict[str, object] = {k: v for k, v in run.data.metrics.items() if not TIMING.search(k)}
        out["train/loss history"] = [
            (m.step, m.value) for m in client.get_metric_history(run.info.run_id, "train/loss")
        ]
        return out


def _differences(a: dict, b: dict, skip: re.Pattern | None = None) -> list[str]:
    keys = sorted(k for k in set(a) | set(b) if not (skip and skip.search(k)))

    def same(x, y) -> bool:
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            return True
        return x == y

    return [f"{k}: {a.get(k)!r} vs {b.get(k)!r}"[:160] for k in keys if not same(a.get(k), b.get(k))]


def _scramble_unlabelled_actions(
    home: Path, targets: set[str], label_ratio: float | None, shots: int | None, seed: int
) -> int:
    """Replace the recorded actions of every target-task trajectory the cell's split leaves
    unlabelled with noise in the cached demonstration files (their checksums rewritten; the source
    tasks' files, which pretraining reads whole, untouched): the trajectories count."""
    import h5py

    from harness.data import demos
    from harness.data.protocol import split

    changed = 0
    rng = np.random.default_rng(1234)
    for path in sorted((home / "demos").rglob("*.hdf5")):
        trajs, _ = demos.load(path)
        if not any(tr.task_id in targets for tr in trajs):
            continue
        unlabeled = {
            (tr.task_id, tr.init_index)
            for tr in split(trajs, seed=seed, label_ratio=label_ratio, shots=shots).unlabeled
        }
        with h5py.File(path, "r+") as f:
            for k, tr in enumerate(trajs):
                if (tr.task_id, tr.init_index) in unlabeled:
                    actions = f["data"][f"demo_{k}"]["actions"]
                    actions[...] = rng.uniform(-1, 1, actions.shape).astype(actions.dtype)
                    changed += 1
        demos.checksum_path(path).write_text(demos.file_digest(path))
    return changed


def check_plugin(
    name: str,
    kind: str | None = None,
    home: Path | None = None,
    only: tuple[str, ...] = CHECKS,
    companions: dict[str, str] | None = None,
    log: Callable[[str], None] = print,
) -> list[Check]:
    """Run the contract checks on plug-in ``name`` (see the module docstring): the smoke cell and
    those of ``only`` (names in ``CHECKS``). ``home`` is the data directory the cells use (a fresh
    temporary one when None, removed afterwards; one holding the smoke demos saves their making)."""
    from harness.config import resolve

    bad = [c for c in only if c not in CHECKS]
    if bad:
        raise UsageError(f"unknown check {bad[0]!r}; valid: {', '.join(CHECKS)}")
    kind = plugin_kind(name, kind)
    for k, v in (companions or {}).items():
        if v not in KINDS[k]:
            raise UsageError(KINDS[k].unknown_message(v))
    slots = dict(SLOTS, **(companions or {}), **{kind: name})
    entry = KINDS[kind].get(name)
    checks: list[Check] = []
    doc = (entry.cls.__doc__ or "").strip()
    args = cell_args(name, kind, companions)
    try:
        cfg = resolve(profile="smoke", flags={f"{k}.name": v for k, v in slots.items()})
        checks.append(
            Check(
                "registered", bool(doc), f"{kind} {name}" + ("" if doc else ": no class docstring for `harness list`")
            )
        )
    except UsageError as exc:
        return [Check("registered", False, f"{kind} {name}: its smoke config does not resolve: {exc}")]

    with tempfile.TemporaryDirectory(prefix="harness-check-") as tmp:
        cells = _Cells(Path(home) if home else Path(tmp), args, log)
        cells.home.mkdir(parents=True, exist_ok=True)
        log(f"check-plugin {kind} {name}: smoke cells in {cells.home} (harness run {' '.join(args)})")

        rc, err = cells.run()
        runs = cells.runs()
        first = runs[-1] if runs else None
        rate = first.data.metrics.get("success_mean") if first else None
        ok = rc == 0 and first is not None and first.info.status == "FINISHED" and rate is not None and 0 <= rate <= 1
        checks.append(Check("smoke cell", ok, f"success {rate:.3f}" if ok else f"exit {rc}: {_last_line(err)}"))
        if not ok:
            return checks
        base = cells.numbers(first)
        done = {first.info.run_id}

        if "same-seed" in only:
            rc, err = cells.run()
            again = cells.runs()[-1]
            done.add(again.info.run_id)
            diff = _differences(base, cells.numbers(again)) if rc == 0 else [f"exit {rc}: {_last_line(err)}"]
            checks.append(Check("same seed, same result", not diff, "identical" if not diff else "; ".join(diff[:3])))

        rc, err, at = cells.interrupted() if "resume" in only else (None, "", 0)
        if rc is None:
            pass
        elif rc == 0:
            # the interrupt fires after training step EVERY: a cell whose training never reaches it has nothing to resume
            checks.append(
                Check(
                    "kill and --resume",
                    None,
                    f"the cell ended without reaching training step {EVERY}: {_last_line(err)}",
                )
            )
        else:
            rc, err = cells.run("--resume")
            resumed = cells.runs()
            killed = [r for r in resumed if r.info.status == "FINISHED" and r.info.run_id not in done]
            if rc != 0 or not killed:
                checks.append(Check("kill and --resume", False, f"resume exit {rc}: {_last_line(err)}"))
            else:
                diff = _differences(base, cells.numbers(killed[-1]))
                detail = f"interrupted at step {at} of {STEPS}, resumed: " + (
                    "identical" if not diff else "; ".join(diff[:3])
                )
                checks.append(Check("kill and --resume", not diff, detail))

        if "hidden-actions" not in only:
            pass
        elif not getattr(METHODS.get(slots["method"]).cls, "uses_unlabeled", False):
            hint = "" if kind == "method" else " (choose one that does with --method)"
            checks.append(
                Check("hidden actions", None, f"the cell's method {slots['method']} reads no unlabelled data{hint}")
            )
        else:
            from harness.experiments.build import make_suite

            targets = {t.id for t in make_suite(cfg).tasks()}
            n = _scramble_unlabelled_actions(cells.home, targets, cfg.data.label_ratio, cfg.data.shots, 0)
            rc, err = cells.run()
            scrambled = cells.runs()[-1]
            diff = (
                _differences(base, cells.numbers(scrambled), FROM_HIDDEN)
                if rc == 0
                else [f"exit {rc}: {_last_line(err)}"]
            )
            moved = _differences(base, cells.numbers(scrambled))
            detail = f"{n} unlabelled trajectories' actions replaced by noise: " + (
                "the results did not move" if not diff else "; ".join(diff[:3])
            )
            if not diff and not moved and n:
                detail += " (nor did the diagnostics: this cell logs none against hidden actions)"
            checks.append(Check("hidden actions", not diff and n > 0, detail))
    return checks


def _last_line(err: str) -> str:
    lines = [ln for ln in (err or "").strip().splitlines() if ln.strip()]
    return lines[-1][:200] if lines else "(no message)"
