"""The ``harness`` command line: run, list, leaderboard."""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from harness.errors import HarnessError, UsageError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and exit code 2, like every other usage error
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="harness", description="Semi-supervised VLA adaptation benchmark harness")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)

    run = sub.add_parser("run", help="run one cell: demos, split, adapt, evaluate, log")
    run.add_argument("--method")
    run.add_argument("--backbone")
    run.add_argument("--suite")
    run.add_argument("--peft", help="adaptation strategy (`harness list peft`): full | linear-probe | adapter | lora | qlora | selective-lora")
    regime = run.add_mutually_exclusive_group()
    regime.add_argument("--label-ratio", type=float, help="fraction of trajectories per task with actions, in (0, 1]")
    regime.add_argument("--shots", type=int, help="labelled trajectories per task (>= 1)")
    run.add_argument("--seed", type=int)
    run.add_argument("--variant", help="robustness variant of the evaluation: unseen-task | lighting | object | "
                                       "distractor | camera (the training data stays the source distribution)")
    run.add_argument("--profile", default="default", help="smoke | default | paper")
    run.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config value, e.g. train.steps=200")
    run.add_argument("--resume", action="store_true", help="continue this cell's interrupted run from its last checkpoint")
    run.add_argument("--print-config", action="store_true", help="print the resolved config and exit")

    pre = sub.add_parser("pretrain", help="pretrain a backbone on a suite's source tasks (cached; cells reuse it)")
    pre.add_argument("--backbone")
    pre.add_argument("--suite")
    pre.add_argument("--profile", default="default", help="smoke | default | paper")
    pre.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config value")

    ls = sub.add_parser("list", help="list registered backbones, methods, suites, peft strategies")
    ls.add_argument("kind", nargs="?", choices=["backbones", "methods", "suites", "peft"])

    lb = sub.add_parser("leaderboard", help="the comparison matrix of finished runs")
    lb.add_argument("--suite")
    lb.add_argument("--format", default="table", help="table | md | csv | html | latex")
    lb.add_argument("--out", type=Path, help="write to this file instead of stdout")
    return p


def cmd_list(args) -> int:
    from harness.registry import KINDS

    kinds = [args.kind] if args.kind else list(KINDS)
    for kind in kinds:
        print(f"{kind}:")
        for entry in KINDS[kind]:
            extra = ""
            if kind == "suites":  # tasks are listed without loading the simulator
                suite = entry.cls()
                extra = f" [{len(suite.tasks())} tasks, {len(suite.source_tasks())} source tasks]"
            print(f"  {entry.name:<16} {entry.description}{extra}")
    return 0


def print_config(cfg) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"config {cfg.config_hash()} ({cfg.method} / {cfg.backbone} / {cfg.suite}, {cfg.label_regime})")
    for col in ("key", "value", "from"):
        table.add_column(col)
    for key, value in cfg.flat().items():
        table.add_row(key, str(value), cfg.provenance.get(key, "flag" if key.endswith(".name") else "default"))
    Console().print(table)


def cmd_run(args) -> int:
    from harness.config import parse_set, resolve

    flags = {
        "method.name": args.method, "backbone.name": args.backbone, "suite.name": args.suite, "peft.name": args.peft,
        "data.label_ratio": args.label_ratio, "data.shots": args.shots, "seed": args.seed,
        "eval.variant": args.variant,
    }
    cfg = resolve(profile=args.profile, overrides=parse_set(args.set), flags=flags)
    print_config(cfg)
    if args.print_config:
        return 0
    from harness.cell import run_cell, summary_rows

    result = run_cell(cfg, resume=args.resume)
    from rich.console import Console
    from rich.table import Table

    variant = f", variant {cfg.eval.variant}" if cfg.eval.variant else ""
    table = Table(title=f"{cfg.method} / {cfg.backbone} / {cfg.suite} ({cfg.label_regime}, seed {cfg.seed}{variant})")
    for col in ("task", "success", "rate %", "95% CI (Wilson)"):
        table.add_column(col)
    for task, k, n, rate, lo, hi in summary_rows(result.records):
        table.add_row(task, f"{k}/{n}", f"{100 * rate:.1f}", f"[{100 * lo:.1f}, {100 * hi:.1f}]")
    console = Console()
    console.print(table)
    console.print(f"mean success {100 * result.success_mean:.1f}%  mlflow run {result.run_id}")
    return 0


def cmd_pretrain(args) -> int:
    from harness.config import parse_set, resolve
    from harness.pretrain import ensure_pretrained
    from harness.registry import BACKBONES, SUITES
    from harness.specs import PolicySpec

    cfg = resolve(profile=args.profile, overrides=parse_set(args.set),
                  flags={"backbone.name": args.backbone, "suite.name": args.suite})
    suite = SUITES.get(cfg.suite).cls(cfg.suite_cfg)
    spec = PolicySpec(suite.obs_spec(cfg.data.image_size), suite.action_spec(), suite.all_instructions())
    path, key = ensure_pretrained(cfg, suite, spec, lambda: BACKBONES.get(cfg.backbone).cls(spec, cfg.backbone_cfg))
    print(f"pretrained {cfg.backbone} on {cfg.suite} source tasks: key {key}, weights {path}")
    return 0


def cmd_leaderboard(args) -> int:
    from harness.leaderboard import FORMATS, collect, render
    from harness.paths import data_dir
    from harness.tracking import Tracker

    if args.format not in FORMATS:
        raise UsageError(f"unknown format {args.format!r}; valid formats: {', '.join(FORMATS)}")
    rows = collect(Tracker(data_dir()).finished_runs(args.suite))
    if not rows:
        print("no finished runs" + (f" for suite {args.suite}" if args.suite else "") + " yet: try `harness run`")
        return 0
    text = render(rows, args.format)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return 0


def _sigterm(signum, frame):  # a kill from outside ends the MLflow run KILLED, like Ctrl-C
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        args = build_parser().parse_args(argv)
        from harness.registry import load_plugins

        load_plugins()
        command = args.command or "run"
        if args.command is None:
            args = build_parser().parse_args(["run", *(argv or [])])
        handler = {"run": cmd_run, "list": cmd_list, "leaderboard": cmd_leaderboard, "pretrain": cmd_pretrain}[command]
        return handler(args)
    except HarnessError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
