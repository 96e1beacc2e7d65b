"""The ``harness`` command line: run, pretrain, sweep, report, leaderboard, server, list."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections import Counter
from pathlib import Path

from harness.api.errors import HarnessError, UsageError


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
    run.add_argument(
        "--peft",
        help="adaptation strategy (`harness list peft`): full | linear-probe | adapter | lora | qlora | selective-lora",
    )
    regime = run.add_mutually_exclusive_group()
    regime.add_argument("--label-ratio", type=float, help="fraction of trajectories per task with actions, in (0, 1]")
    regime.add_argument("--shots", type=int, help="labelled trajectories per task (>= 1)")
    run.add_argument("--seed", type=int)
    run.add_argument(
        "--variant",
        help="robustness variant of the evaluation: unseen-task | lighting | object | "
        "distractor | camera (the training data stays the source distribution)",
    )
    run.add_argument("--profile", default="default", help="smoke | default | paper")
    run.add_argument(
        "--device",
        help="where the policy trains and acts: auto (default: CUDA when available) | cpu | "
        "cuda | cuda:N (train.device)",
    )
    run.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override any config value, e.g. train.steps=200"
    )
    run.add_argument(
        "--resume", action="store_true", help="continue this cell's interrupted run from its last checkpoint"
    )
    run.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    run.add_argument("-v", "--verbose", action="store_true", help="print the resolved config (with sources) first")

    chk = sub.add_parser(
        "check-plugin",
        help="contract checks of a registered method, backbone or suite on smoke cells (fresh data directory)",
    )
    chk.add_argument("name", help="the registered name (`harness list`)")
    chk.add_argument("--kind", help="method | backbone | suite (when the name is registered as several)")
    chk.add_argument("--home", help="data directory for the check's cells (default: a temporary one, removed after)")
    chk.add_argument("--method", help="the cell's method when the plug-in is not one (default: supervised)")
    chk.add_argument("--backbone", help="the cell's backbone when the plug-in is not one (default: openvla)")
    chk.add_argument("--suite", help="the cell's suite when the plug-in is not one (default: dmc-reacher)")
    chk.add_argument(
        "--checks",
        default="same-seed,resume,hidden-actions",
        help="which checks beside the smoke cell: same-seed, resume, hidden-actions (comma-separated)",
    )

    pre = sub.add_parser("pretrain", help="pretrain a backbone on a suite's source tasks (cached; cells reuse it)")
    pre.add_argument("--backbone")
    pre.add_argument("--suite")
    pre.add_argument("--profile", default="default", help="smoke | default | paper")
    pre.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config value")

    ls = sub.add_parser("list", help="list registered backbones, methods, suites, peft strategies")
    ls.add_argument("kind", nargs="?", choices=["backbones", "methods", "suites", "peft", "presets"])
    ls.add_argument(
        "--details",
        action="store_true",
        help="suites: protocol constants, target robot, and what the "
        "demonstrations cached in this data directory measured "
        "of each expert (success, mean |a_t - a_t-1|)",
    )

    sw = sub.add_parser(
        "sweep", help="run a preset's cells: skips finished ones, resumes interrupted ones, retries a failed one once"
    )
    _selection_args(sw)
    sw.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value in every cell")
    sw.add_argument(
        "--dry-run", action="store_true", help="list the cells, their state and the estimated time; run nothing"
    )
    sw.add_argument(
        "--sequential",
        action="store_true",
        help="evaluate each method's cell against its supervised cell (same seed) pair by pair, stopping once decided",
    )
    sw.add_argument("--executor", default="local", help="local | ray")
    sw.add_argument(
        "--workers", type=int, default=0, help="cells at once (0: sized to this machine's cores and memory)"
    )
    sw.add_argument("--retries", type=int, default=1, help="reruns of a failed cell (resuming it)")
    sw.add_argument("--gpus-per-cell", type=float, default=0.0, help="ray: GPUs each cell's task asks for")
    sw.add_argument("--ray-address", help="ray: the cluster to join (default: RAY_ADDRESS, else a local instance)")

    rp = sub.add_parser("report", help="Markdown, HTML and LaTeX report of a preset's finished cells, with plots")
    _selection_args(rp)
    rp.add_argument("--set", action="append", metavar="KEY=VALUE", help="the same overrides the sweep had")
    rp.add_argument("--out", type=Path, help="output folder (default: $HARNESS_HOME/reports/PRESET)")
    rp.add_argument("--sequential", action="store_true", help="the cells of `harness sweep --sequential`")
    rp.add_argument(
        "--baseline",
        help="row the paired differences compare against (default: the supervised row "
        "with the same PEFT, else the first supervised row)",
    )

    sv = sub.add_parser("server", help="start the MLflow tracking server on this data directory (for several workers)")
    sv.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    sv.add_argument("--port", type=int, default=5000)
    sv.add_argument(
        "--token-file",
        type=Path,
        help="file holding the token workers send as MLFLOW_TRACKING_TOKEN; required on any host but "
        "127.0.0.1 / localhost / ::1 (or set HARNESS_SERVER_TOKEN)",
    )
    sv.add_argument("--allowed-hosts", help="comma-separated Host headers to accept besides the bound address")
    sv.add_argument("--workers", type=int, help="server processes (default: one per two cores, at most 4)")

    se = sub.add_parser("serve", help="serve a trained policy over openpi's websocket protocol (for any openpi client)")
    se.add_argument(
        "policy",
        help="a finished run's id in this data directory, or a folder with its config.json and policy.safetensors",
    )
    se.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    se.add_argument("--port", type=int, default=8000, help="port (0: a free one, printed)")
    se.add_argument(
        "--api-key",
        help="key clients send as 'Authorization: Api-Key <key>'; required on any host "
        "but 127.0.0.1 / localhost / ::1 (or --api-key-file, or HARNESS_SERVE_API_KEY)",
    )
    se.add_argument("--api-key-file", type=Path, help="file holding the API key")
    se.add_argument("--keymap", default="harness", help="observation keys: harness | libero | camera=key,...")

    cp = sub.add_parser("compare", help="evaluate two trained policies pair by pair until a sequential test decides")
    cp.add_argument("a", help="policy A (the baseline): a finished run's id, or a folder with its artifacts")
    cp.add_argument("b", help="policy B: a finished run's id, or a folder with its artifacts")
    cp.add_argument("--suite", required=True, help="the suite both were trained on")
    cp.add_argument("--alpha", type=float, default=0.05, help="chance of ever declaring a wrong ordering")
    cp.add_argument("--cap", type=int, help="most pairs to evaluate (default: the runs' fixed evaluation count)")
    cp.add_argument("--split", default="eval", help="eval | val: the initial states to use")

    ex = sub.add_parser("export", help="write this store's finished runs to a portable file (for `harness import`)")
    ex.add_argument("file", type=Path, help="output file, gzipped JSON lines (e.g. runs.jsonl.gz)")
    ex.add_argument("--suites", help="comma-separated suites to export (default: every suite)")
    im = sub.add_parser("import", help="add the finished runs of `harness export` files to this store")
    im.add_argument("files", type=Path, nargs="+", help="files written by `harness export`")

    lb = sub.add_parser("leaderboard", help="the comparison matrix of finished runs")
    lb.add_argument("--suite")
    lb.add_argument("--format", default="table", help="table | md | csv | html | latex")
    lb.add_argument("--out", type=Path, help="write to this file instead of stdout")
    return p


def _selection_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        required=True,
        help="main | cross-benchmark | many-model | label-ratio | few-shot | "
        "efficiency | ablation-components | ablation-reliability | "
        "ablation-teacher | robustness | headroom, or one a plug-in registered (`harness list presets`)",
    )
    p.add_argument("--suites", help="comma-separated suites (default: the preset's)")
    p.add_argument("--backbones", help="comma-separated backbones to keep")
    p.add_argument("--methods", help="comma-separated methods to keep")
    p.add_argument("--rows", help="comma-separated table rows to keep (by their label, e.g. 'State-Pseudo')")
    p.add_argument("--seeds", type=int, default=1, help="seeds per cell (0 .. N-1)")
    p.add_argument("--profile", default="default", help="smoke | default | paper")


def _selection(args):
    from harness.experiments.presets import Options, expand

    split = lambda v: tuple(x.strip() for x in v.split(",") if x.strip()) if v else ()  # noqa: E731
    opts = Options(split(args.suites), split(args.backbones), split(args.methods), args.seeds, split(args.rows))
    return expand(args.preset, opts)


def _time_guess(jobs: list, workers: int, sources: Counter | None = None) -> str:
    """The dry run's estimate for these jobs: the sum of their estimates over the workers, and the
    floor of the cells whose analogues logged their CPU time."""
    from harness.experiments.sweep import fmt_duration

    known = [j.estimate_s for j in jobs if j.estimate_s is not None]
    if not known:
        return "no estimate: this store has no finished run of a comparable cell to measure from"
    unknown = len(jobs) - len(known)
    floors = [j.floor_s for j in jobs if j.floor_s is not None]
    floor = (
        f"; at least {fmt_duration(sum(floors))} alone"
        + (
            f" for the {len(floors)} of {len(jobs)} cells whose analogues logged their CPU time"
            if len(floors) < len(jobs)
            else ""
        )
        + " (their CPU seconds over all cores, whatever the workers)"
        if floors
        else ""
    )
    how = ""
    if sources is not None:
        kinds = ", ".join(f"{n} from {h}" for h, n in sources.most_common())
        how = f" [estimates: {kinds}; medians of finished runs' wall times in this store]"
    return (
        f"estimated {fmt_duration(sum(known) / workers)}"
        + (f" plus {unknown} cell(s) with no measured analogue" if unknown else "")
        + how
        + floor
    )


def cmd_sweep(args) -> int:
    from harness.api.paths import data_dir, sub
    from harness.config import parse_set, resolve
    from harness.experiments.sweep import (
        EXECUTORS,
        auto_workers,
        fmt_duration,
        label_collapse_warnings,
        make_executor,
        make_plan,
        run_plan,
    )
    from harness.tracking.store import Tracker

    if args.executor not in EXECUTORS:
        raise UsageError(f"unknown executor {args.executor!r}; valid executors: {', '.join(EXECUTORS)}")
    if args.workers < 0:
        raise UsageError(f"--workers {args.workers} must be >= 0 (0: automatic)")
    if args.retries < 0:
        raise UsageError(f"--retries {args.retries} must be >= 0")
    from harness.experiments.presets import SEQUENTIAL_KEY, sequential_cells

    cells = _selection(args)
    extra = parse_set(args.set)
    if args.sequential:
        cells = sequential_cells(cells, args.profile, extra)
    home = data_dir()
    plan = make_plan(cells, args.profile, extra, Tracker(home), sub("sweeps") / args.preset)
    threads = resolve(profile=args.profile, overrides=extra).train.threads
    workers = args.workers or auto_workers(threads)
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"sweep {args.preset} ({args.profile} profile): {len(plan.jobs)} cells")
    for col in ("key", "cell", "row", "column", "state", "estimate"):
        table.add_column(col)
    for j in plan.jobs:
        table.add_row(j.key, j.spec.label(), j.spec.row, j.spec.column, plan.state[j.key], fmt_duration(j.estimate_s))
    console = Console(width=220)
    console.print(table)
    todo = plan.todo()
    states = ", ".join(f"{n} {s}" for s, n in sorted(Counter(plan.state.values()).items()))
    guess = _time_guess(todo, workers, plan.estimate_source)
    print(f"{len(plan.jobs)} cells ({states}); {len(todo)} to run on {workers} worker(s) ({args.executor}); {guess}")
    if len(todo) < len(plan.jobs):  # the whole table's time, as if none had run (issue 37's figure)
        print(f"the whole table ({len(plan.jobs)} cells, none run): {_time_guess(plan.jobs, workers)}")
    for w in label_collapse_warnings(plan, args.profile, extra):
        print(f"warning: {w}")
    if args.dry_run:
        return 0
    executor = make_executor(args.executor, workers, threads, args.gpus_per_cell, args.ray_address)
    t0 = time.time()
    # sequential cells read their baseline's finished episodes: the baselines run first
    is_seq = lambda c: any(k == SEQUENTIAL_KEY for k, _ in c.sets)  # noqa: E731
    phases = [[c for c in cells if not is_seq(c)], [c for c in cells if is_seq(c)]] if args.sequential else [cells]
    counts: Counter = Counter()
    for phase in (p for p in phases if p):
        sub_plan = make_plan(phase, args.profile, extra, Tracker(home), sub("sweeps") / args.preset)
        counts.update(run_plan(sub_plan, executor, retries=args.retries))
    print(
        f"sweep {args.preset}: {counts['finished']} run, {counts['skipped']} already finished, "
        f"{counts['failed']} failed, in {fmt_duration(time.time() - t0)}"
    )
    return 0 if counts["failed"] == 0 else 1


def cmd_report(args) -> int:
    from harness.api.paths import data_dir
    from harness.config import parse_set
    from harness.results.report import write_report

    cells = _selection(args)
    if args.sequential:
        from harness.experiments.presets import sequential_cells

        cells = sequential_cells(cells, args.profile, parse_set(args.set))
    out = args.out or data_dir() / "reports" / args.preset  # created only once there is something to write
    files = write_report(args.preset, cells, args.profile, parse_set(args.set), out, data_dir(), baseline=args.baseline)
    for f in files:
        print(f"wrote {f}")
    return 0


LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def _secret(path: Path | None, flag: str, env: str) -> str | None:
    """A token or key from the file ``flag`` names, else from the environment variable ``env``."""
    import os

    if path is not None:
        if not path.is_file():
            raise UsageError(f"{flag} {path}: no such file")
        token = path.read_text().strip()
        if not token:
            raise UsageError(f"{flag} {path} is empty")
        return token
    return os.environ.get(env) or None


def _server_token(args) -> str | None:
    return _secret(args.token_file, "--token-file", "HARNESS_SERVER_TOKEN")


def cmd_compare(args) -> int:
    from harness.experiments.compare import compare

    if args.split not in ("eval", "val"):
        raise UsageError(f"unknown --split {args.split!r}; valid: eval, val")
    r = compare(args.a, args.b, args.suite, alpha=args.alpha, cap=args.cap, split=args.split)
    fixed = f"{r.fixed_n}" if r.fixed_n < 10**6 else "more than a million (equal rates)"
    print(
        f"decision: {r.decision} (alpha {args.alpha:g}) after {r.pairs} of at most {r.cap} pairs: "
        f"A {r.successes_a}/{r.pairs}, B {r.successes_b}/{r.pairs}; {r.episodes} episodes run"
        + (f" (+{r.resumed_pairs} pairs resumed)" if r.resumed_pairs else "")
    )
    print(f"a fixed-N test with 80% power at these rates would need {fixed} pairs; mlflow run {r.run_id}")
    return 0


def cmd_serve(args) -> int:
    from harness.serving.policy import ServedPolicy
    from harness.serving.server import serve

    key = args.api_key or _secret(args.api_key_file, "--api-key-file", "HARNESS_SERVE_API_KEY")
    if args.host not in LOOPBACK_HOSTS and key is None:
        raise UsageError(
            f"--host {args.host} lets other machines drive this policy: give --api-key, --api-key-file or "
            "HARNESS_SERVE_API_KEY (openpi's client sends it as 'Authorization: Api-Key <key>')"
        )
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port} is outside 0..65535")
    policy = ServedPolicy.load(args.policy, args.keymap)
    policy.pin_numerics()
    meta = policy.metadata()
    address = _reachable_address(args.host)

    def ready(port: int) -> None:
        print(
            f"serving {meta['name']} ({policy.source}) on ws://{address}:{port} "
            f"(openpi protocol, keys: {', '.join(meta['observation_keys'])}; health: http://{address}:{port}/healthz)",
            flush=True,
        )

    try:
        serve(policy, args.host, args.port, key, ready)
    except OSError as exc:
        raise HarnessError(f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}") from None
    print("server stopped", flush=True)
    return 0


def _reachable_address(host: str) -> str:
    """The address a worker on another machine can use for a server bound to ``host``."""
    import socket

    if host not in ("0.0.0.0", "::", ""):
        return host
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # the interface of the default route
        try:
            s.connect(("10.255.255.255", 1))
            return s.getsockname()[0]
        except OSError:
            return socket.gethostname()


def cmd_server(args) -> int:
    import os

    from harness.api.paths import data_dir
    from harness.tracking.store import prepare_local_store

    token = _server_token(args)
    if args.host not in LOOPBACK_HOSTS and token is None:
        raise UsageError(
            f"--host {args.host} lets other machines write to this store: give a token "
            "(--token-file FILE or HARNESS_SERVER_TOKEN) that workers send as MLFLOW_TRACKING_TOKEN"
        )
    workers = args.workers or max(1, min(4, (os.cpu_count() or 2) // 2))
    if workers < 1:
        raise UsageError(f"--workers {workers} must be >= 1")
    home = data_dir()
    prepare_local_store(home)  # migrated under the store's lock before the server opens it
    artifacts = home / "server-artifacts"
    artifacts.mkdir(exist_ok=True)
    address = _reachable_address(args.host)
    cmd = [
        "server",
        "--backend-store-uri",
        f"sqlite:///{home / 'mlflow.db'}",
        "--serve-artifacts",
        "--artifacts-destination",
        str(artifacts),
        "--host",
        args.host,
        "--port",
        str(args.port),
        "--workers",
        str(workers),
    ]
    if args.allowed_hosts or args.host not in LOOPBACK_HOSTS:
        # MLflow checks the Host header (DNS rebinding); the address workers use must pass it.
        names = {h for h in (args.host, address, "localhost", "127.0.0.1") if h not in ("0.0.0.0", "::")}
        extra = [h.strip() for h in (args.allowed_hosts or "").split(",") if h.strip()]
        hosts = sorted({*names, *(f"{h}:{args.port}" for h in names), *extra})
        cmd += ["--allowed-hosts", ",".join(hosts)]
    # MLflow's job executor (GenAI scorers) is not used by the harness and costs seconds at start.
    os.environ.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")
    if token is not None:
        cmd += ["--app-name", "harness-token"]  # harness/tracking/server_app.py
        os.environ["HARNESS_SERVER_TOKEN"] = token
    hint = f"MLFLOW_TRACKING_URI=http://{address}:{args.port}"
    if token is not None:
        hint += " MLFLOW_TRACKING_TOKEN=<the token>"
    print(
        f"MLflow tracking server on http://{args.host}:{args.port} for {home} ({workers} worker(s)"
        f"{', token required' if token else ''}); point workers at it with {hint}",
        flush=True,
    )
    # MLflow's own `mlflow server`, run in this process: MLflow is imported already (the store was
    # prepared above), so a second interpreter would only import it again. It forwards SIGTERM and
    # SIGINT to the uvicorn process it starts.
    from mlflow.cli import cli as mlflow_cli

    mlflow_cli.main(args=cmd, prog_name="mlflow", standalone_mode=False)
    return 0


def cmd_export(args) -> int:
    from harness.api.paths import data_dir
    from harness.tracking.store import Tracker
    from harness.tracking.transfer import export_runs

    suites = tuple(x.strip() for x in (args.suites or "").split(",") if x.strip())
    n = export_runs(Tracker(data_dir()), args.file, suites)
    print(f"exported {n} finished run(s) to {args.file}")
    return 0


def cmd_import(args) -> int:
    from harness.api.paths import data_dir
    from harness.tracking.store import Tracker
    from harness.tracking.transfer import import_runs

    tracker = Tracker(data_dir())
    for f in args.files:
        if not f.is_file():
            raise UsageError(f"no such export file: {f}")
        added, skipped = import_runs(tracker, f)
        print(f"{f}: imported {added} run(s), {skipped} already in this store")
    return 0


def cmd_list(args) -> int:
    from harness.api.registry import KINDS

    kinds = [args.kind] if args.kind else list(KINDS)
    for kind in kinds:
        print(f"{kind}:")
        if kind == "presets":  # the built-in tables first; the registry holds plug-ins' own
            from harness.experiments.presets import PRESETS

            for name, preset in PRESETS.items():
                print(f"  {name:<20} {preset.caption}")
        for entry in KINDS[kind]:
            extra = ""
            if kind == "suites":  # tasks are listed without loading the simulator
                suite = entry.cls()
                real = "real LIBERO, " if getattr(suite, "real_libero", False) else ""
                try:
                    extra = f" [{real}{len(suite.tasks())} tasks, {len(suite.source_tasks())} source tasks]"
                except HarnessError as exc:  # a suite whose simulator is not installed still lists
                    extra = f" [{real}unavailable: {exc}]"
            print(f"  {entry.name:<20} {entry.description}{extra}")
            if kind == "suites" and getattr(args, "details", False):
                _suite_details(entry.cls())
    return 0


def _suite_details(suite) -> None:
    from harness.api.paths import sub
    from harness.data.demos import cached_expert_stats

    proto = suite.protocol()
    limits = sorted(set(proto["max_episode_steps"].values()))
    robot = proto.get("embodiment", "source")
    rewiring = proto.get("rewiring")
    robot += (
        f" (robot[j] = signs[j] * action[perm[j]], perm {rewiring['perm']}, signs {rewiring['signs']})"
        if robot == "rewired" and rewiring
        else ""
    )
    print(
        f"      control {proto['control_hz']:g} Hz; episode limit {', '.join(map(str, limits))} steps; "
        f"expert {proto['expert_version']}; target robot: {robot}"
    )
    for shift in suite.shifts:  # suite.shift: what each target shift sets
        sets = ", ".join(f"{k}={v}" for k, v in suite.shift_defaults.get(shift, {}).items())
        print(f"      shift {shift}{' (default)' if shift == 'cold' else ''}{': ' + sets if sets else ''}")
    stats = cached_expert_stats(sub("demos"), suite.name)
    if not stats:
        print("      expert: no demonstrations cached in this data directory yet (a cell makes them)")
    for st in stats:
        kind = "source" if set(st["tasks"]) <= {t.id for t in suite.source_tasks()} else "target"
        print(
            f"      expert on {len(st['tasks'])} {kind} tasks ({st['demos']} demos): success {100 * st['success']:.0f}%, "
            f"mean |a_t - a_t-1| {st['action_change']:.3f}, length {st['mean_length']:.0f} (max {st['max_length']})"
        )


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
        "method.name": args.method,
        "backbone.name": args.backbone,
        "suite.name": args.suite,
        "peft.name": args.peft,
        "data.label_ratio": args.label_ratio,
        "data.shots": args.shots,
        "seed": args.seed,
        "eval.variant": args.variant,
        "train.device": args.device,
    }
    cfg = resolve(profile=args.profile, overrides=parse_set(args.set), flags=flags)
    if not args.print_config:
        from harness.kernels import ensure

        ensure(cfg.train.cpu_kernels, _ARGV)  # portable: this process starts again with the kernels fixed
    if args.print_config or args.verbose:  # otherwise the cell starts with one line (run_cell's); MLflow logs it all
        print_config(cfg)
    if args.print_config:
        return 0
    from harness.experiments.cell import run_cell, summary_rows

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
    m = result.metrics
    if "avg_len" in m:  # a suite scored by sub-tasks completed (CALVIN's average length)
        chain = " ".join(
            f"{k}:{100 * m[f'chain_success/{k}']:.0f}%" for k in range(1, 100) if f"chain_success/{k}" in m
        )
        console.print(
            f"average length {m['avg_len']:.2f} [{m['avg_len_ci_low']:.2f}, {m['avg_len_ci_high']:.2f}]  "
            f"first k sub-tasks done: {chain}"
        )
    if "lam/codes_used" in m:
        state = "COLLAPSED: one code after warm-up, the latent carries nothing" if result.collapsed else "in use"
        console.print(
            f"latent codebook {state} (codes used {m['lam/codes_used']:.0f}, perplexity {m['lam/perplexity']:.2f}; "
            f"latent probe error {m.get('lam/latent_probe_error', float('nan')):.3f} against the state's "
            f"{m.get('lam/state_probe_error', float('nan')):.3f})"
        )
    return 0


def cmd_check_plugin(args) -> int:
    from pathlib import Path

    from harness.experiments.plugin_check import check_plugin

    only = tuple(c.strip() for c in args.checks.split(",") if c.strip())
    companions = {k: v for k in ("method", "backbone", "suite") if (v := getattr(args, k))}
    checks = check_plugin(args.name, args.kind, Path(args.home) if args.home else None, only, companions)
    for c in checks:
        mark = {True: "PASS", False: "FAIL", None: "n/a "}[c.ok]
        print(f"{mark}  {c.name}: {c.detail}")
    failed = [c.name for c in checks if c.ok is False]
    print(f"check-plugin {args.name}: " + (f"FAILED ({', '.join(failed)})" if failed else "every check passed"))
    return 1 if failed else 0


def cmd_pretrain(args) -> int:
    from harness.config import parse_set, resolve
    from harness.experiments.build import make_suite, policy_spec, pretrained

    cfg = resolve(
        profile=args.profile,
        overrides=parse_set(args.set),
        flags={"backbone.name": args.backbone, "suite.name": args.suite},
    )
    from harness.kernels import ensure

    ensure(cfg.train.cpu_kernels, _ARGV)
    suite = make_suite(cfg)
    path, key = pretrained(cfg, suite, policy_spec(suite, cfg.data.image_size))
    print(f"pretrained {cfg.backbone} on {cfg.suite} source tasks: key {key}, weights {path}")
    return 0


def cmd_leaderboard(args) -> int:
    from harness.api.paths import data_dir
    from harness.results import model
    from harness.results.leaderboard import FORMATS, collect, render
    from harness.tracking.store import Tracker

    if args.format not in FORMATS:
        raise UsageError(f"unknown format {args.format!r}; valid formats: {', '.join(FORMATS)}")
    rows = collect(model.collect(Tracker(data_dir()), args.suite))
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


_ARGV: list[str] = []  # the command line main() was given (a portable cell re-executes it)


# Commands that touch only the store: they skip importing the plug-ins (torch, the simulators: seconds
# that `harness server` would otherwise spend before it answers /health).
STORE_ONLY = ("server", "export", "import")


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _sigterm)
    _ARGV[:] = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        from harness.api.registry import load_plugins

        command = args.command or "run"
        if command not in STORE_ONLY:
            load_plugins()
        if args.command is None:
            args = build_parser().parse_args(["run", *(argv or [])])
        handler = {
            "run": cmd_run,
            "list": cmd_list,
            "leaderboard": cmd_leaderboard,
            "pretrain": cmd_pretrain,
            "check-plugin": cmd_check_plugin,
            "sweep": cmd_sweep,
            "report": cmd_report,
            "server": cmd_server,
            "serve": cmd_serve,
            "compare": cmd_compare,
            "export": cmd_export,
            "import": cmd_import,
        }[command]
        return handler(args)
    except HarnessError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
