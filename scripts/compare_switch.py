"""Does a switch change a preset's results? The numerics check of issue 37 (docs/speed.md).

Every cell of a preset, run without and with a switch (one ``--set`` key=value in the cell's key,
e.g. ``train.optimizer_impl=fused``), row by row: each side's mean success with its 95% interval (the
report's) and the paired difference (with - without)
over the episodes that share seed, task and initial state (:mod:`harness.results.switch`). Reads the
store only; exits 1 when a row lands outside.

Usage: .venv/bin/python scripts/compare_switch.py --preset headroom --suites dmc-reacher --seeds 3 \
    --set suite.shift=cold --switch train.optimizer_impl=fused
"""

from __future__ import annotations

import argparse
import sys

from harness.api.paths import data_dir
from harness.cli import _selection, _selection_args
from harness.config import parse_set
from harness.results.report.collect import gather
from harness.results.switch import compare_rows, row_name
from harness.tracking.store import Tracker


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _selection_args(p)  # the selection flags of `harness sweep` / `report`, expanded the same way
    p.add_argument("--set", action="append", default=[], help="key=value for both sides")
    p.add_argument("--switch", required=True, help="key=value: the switch whose effect is measured")
    args = p.parse_args(argv)
    cells = _selection(args)
    base, switch = parse_set(args.set), parse_set([args.switch])
    if set(switch) & set(base):
        p.error(f"--switch {args.switch} is also in --set; give it once")
    tracker = Tracker(data_dir())
    without, _ = gather(cells, args.profile, base, tracker)
    with_, _ = gather(cells, args.profile, {**base, **switch}, tracker)
    pct = lambda e: f"{100 * e.mean:5.1f} [{100 * e.low:5.1f}, {100 * e.high:5.1f}]"  # noqa: E731
    print(f"{'row':46s} {'seeds':>5s}  {'without':19s}  {'with':19s}  {'with - without (paired)':23s}  verdict")
    rows = compare_rows(without, with_, [row_name(c) for c in cells])
    for r in rows:
        seeds = "{}/{}".format(*r.seeds)
        if r.verdict == "missing":
            print(f"{r.row:46s} {seeds:>5s}  missing")
            continue
        d = r.diff
        diff = f"{100 * d.mean:+5.1f} [{100 * d.low:+5.1f}, {100 * d.high:+5.1f}] ({r.pairs})"
        print(f"{r.row:46s} {seeds:>5s}  {pct(r.without)}  {pct(r.with_)}  {diff:23s}  {r.verdict}")
    print(f"switch: {args.switch}; seeds: finished without/with; pairs: episodes paired on seed, task, initial state")
    return 1 if any(r.verdict == "outside" for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
