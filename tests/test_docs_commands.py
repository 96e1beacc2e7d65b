"""Every shell command the README and docs/ show still works: each `harness` command parses with the
CLI's own parser, each `harness run` resolves its config, each sweep lists its cells (`--dry-run`, an
empty store), and each script or benchmark a page names exists."""

import re
import shlex
from pathlib import Path

import pytest
from conftest import REPO

from harness.api.registry import load_plugins
from harness.cli import build_parser, main

load_plugins()

PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), *sorted((REPO / "docs").glob("*/README.md"))]
FENCE = re.compile(r"^```(\w*)\s*$")
SHELL = ("", "bash", "sh", "console", "shell")
# Names of the example plug-in package and of the docs' sketch, registered only once installed.
PLUGIN_NAMES = {"topk-pseudo", "dots", "dots-study", "mine"}
PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*$")  # RUN_ID, FILE, N, ...


def _shell_lines(page: Path):
    lang, buf = None, []
    for raw in page.read_text().splitlines():
        m = FENCE.match(raw.strip())
        if m:
            lang = None if lang is not None else m.group(1)
            continue
        if lang is None or lang not in SHELL:
            continue
        if buf and buf[-1].endswith("\\"):
            buf[-1] = buf[-1][:-1] + " " + raw.strip()
        else:
            buf.append(raw.strip())
    return buf


def _commands():
    """(page, command text) for every command in a shell block, split at && and ;."""
    out = []
    for page in PAGES:
        for line in _shell_lines(page):
            for part in re.split(r"&&|;", line):
                part = part.strip()
                if part:
                    out.append((page.relative_to(REPO).as_posix(), part))
    return out


def _tokens(text: str, optional: bool) -> list[str]:
    """The command's words: the usage notation's [optional] parts dropped (or kept, ``optional``),
    the first of a|b alternatives, ``...`` dropped, comments cut, env assignments skipped."""
    text = re.sub(r"\[([^\[\]]*)\]", (lambda m: m.group(1)) if optional else "", text)
    text = re.sub(r"<[^<>]*>", "X", text)  # <run id>: a placeholder
    words = [w for w in shlex.split(text, comments=True) if w != "..."]
    while words and re.match(r"^[A-Z_]+=", words[0]):
        words.pop(0)
    return [w.split("|")[0] if "|" in w and not w.startswith(("ws:", "http")) else w for w in words]


def _harness_argv(words: list[str]) -> list[str] | None:
    if not words or Path(words[0]).name != "harness":
        return None
    argv = words[1:]
    if not argv or argv[0] not in build_parser()._subparsers._group_actions[0].choices:
        argv = ["run", *argv]  # `harness` alone, or with run's options, is `harness run`
    return [("1" if w == "N" else "x") if PLACEHOLDER.match(w) else w for w in argv]


def _harness_commands():
    out = []
    for page, text in _commands():
        for optional in (False, True):
            argv = _harness_argv(_tokens(text, optional))
            if argv is not None and (page, argv) not in out:
                out.append((page, argv))
    return out


HARNESS = _harness_commands()


def _needs_plugin(argv: list[str]) -> bool:
    return bool(PLUGIN_NAMES & {n for w in argv for n in w.split(",")})


def test_the_pages_show_commands_at_all():
    assert len(HARNESS) >= 20 and any(p == "README.md" for p, _ in HARNESS)


@pytest.mark.parametrize("page,argv", HARNESS, ids=[f"{p}:{' '.join(a)[:60]}" for p, a in HARNESS])
def test_each_harness_command_parses(page, argv):
    from harness.api.errors import UsageError

    try:
        build_parser().parse_args(argv)
    except (SystemExit, UsageError) as exc:  # the CLI's one-line usage error
        pytest.fail(f"{page}: `harness {' '.join(argv)}` does not parse: {exc}")


RUNS = [(p, a) for p, a in HARNESS if a[0] == "run" and not _needs_plugin(a) and "x" not in a]


@pytest.mark.parametrize("page,argv", RUNS, ids=[f"{p}:{' '.join(a)[:60]}" for p, a in RUNS])
def test_each_run_command_resolves_its_config(page, argv, empty_home, capsys):
    rc = main([*argv, "--print-config"])
    err = capsys.readouterr().err
    assert rc == 0, f"{page}: `harness {' '.join(argv)}` does not resolve: {err.strip()}"


SWEEPS = [(p, a) for p, a in HARNESS if a[0] == "sweep" and not _needs_plugin(a) and "x" not in a]


@pytest.mark.parametrize("page,argv", SWEEPS, ids=[f"{p}:{' '.join(a)[:60]}" for p, a in SWEEPS])
def test_each_sweep_command_lists_its_cells(page, argv, empty_home, capsys):
    dry = [w for w in argv if w not in ("--dry-run",)] + ["--dry-run"]
    rc = main(dry)
    err = capsys.readouterr().err
    assert rc == 0, f"{page}: `harness {' '.join(dry)}` fails: {err.strip()}"


FOREIGN = ("uv",)  # openpi's own commands, run in openpi's checkout on the GPU machine


def _files_named():
    out = set()
    for page, text in _commands():
        words = _tokens(text, optional=True)
        if words and words[0] in FOREIGN:
            continue
        out |= {(page, w) for w in words if re.match(r"^(scripts|benchmarks|examples)/[\w./-]+$", w)}
    return sorted(out)


def test_each_script_and_benchmark_a_page_runs_exists():
    missing = [f"{page}: {path}" for page, path in _files_named() if not (REPO / path).exists()]
    assert _files_named() and not missing, "\n".join(missing)
