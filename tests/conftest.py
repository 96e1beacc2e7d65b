"""Shared fixtures: every test gets its own HARNESS_HOME; smoke demos are generated once and copied in."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# A test run started in the background of a non-interactive shell (`pytest &` in a script) inherits
# SIGINT ignored, and so would every cell it starts: Python then installs no KeyboardInterrupt handler
# and the Ctrl-C tests' interrupts are silently dropped. The cells must see SIGINT as a user's would.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
if "PYTEST_XDIST_WORKER" in os.environ:  # torch jobs side by side: idle threads sleep instead of spinning
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ["MLFLOW_DISABLE_TELEMETRY"] = "true"
os.environ.pop("MLFLOW_TRACKING_URI", None)

REPO = Path(__file__).resolve().parent.parent
SMOKE = ["--profile", "smoke"]


def _shared_dir(tmp_path_factory, name: str) -> Path:
    """A directory every worker of one parallel run (pytest-xdist) shares: the base temp's parent
    when there are workers, this process's own base temp otherwise."""
    base = tmp_path_factory.getbasetemp()
    return (base.parent if "PYTEST_XDIST_WORKER" in os.environ else base) / name


@pytest.fixture(scope="session")
def smoke_demo_cache(tmp_path_factory) -> Path:
    """The smoke-profile demos of dmc-reacher (target and source tasks) and the smoke-pretrained
    openvla checkpoint, made once per test run (the first worker to ask makes them; the others wait
    on the lock and read them)."""
    from filelock import FileLock

    home = _shared_dir(tmp_path_factory, "demo-cache")
    with FileLock(str(home) + ".lock"):
        if not (home / "done").exists():
            shutil.rmtree(home, ignore_errors=True)  # a half-made cache of a killed run
            home.mkdir(parents=True)
            env = dict(os.environ, HARNESS_HOME=str(home))
            subprocess.run([sys.executable, "-c", _GEN], env=env, check=True, cwd=REPO)
            (home / "done").touch()
    return home


_GEN = """
from harness.api.registry import load_plugins; load_plugins()
from harness.config import resolve
from harness.data import demos
from harness.experiments.build import make_suite, policy_spec, pretrained
from harness.api.paths import sub
for suite_name in ("dmc-reacher",):
    cfg = resolve(profile="smoke", flags={"suite.name": suite_name})
    suite = make_suite(cfg)
    demos.build_or_load(suite, suite.tasks(), cfg.data.demos_per_task, cfg.data.image_size, sub("demos"))
    pretrained(cfg, suite, policy_spec(suite, cfg.data.image_size))
"""


@pytest.fixture(scope="session")
def empty_store(tmp_path_factory) -> Path:
    """An MLflow sqlite file with its schema migrated and no runs, made once per test session:
    creating a store runs ~30 schema migrations (2-4 s), which every fresh data directory
    would otherwise repeat. It holds no harness experiment, so each test's Tracker creates its
    own, with artifacts under that test's data directory."""
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    d = tmp_path_factory.mktemp("empty-store")
    store = SqlAlchemyStore(f"sqlite:///{d / 'mlflow.db'}", str(d / "unused-artifacts"))
    store.engine.dispose()
    return d / "mlflow.db"


def _fresh_home(path: Path, store: Path, monkeypatch) -> Path:
    path.mkdir(parents=True)
    shutil.copyfile(store, path / "mlflow.db")
    monkeypatch.setenv("HARNESS_HOME", str(path))
    return path


@pytest.fixture
def home(tmp_path, monkeypatch, smoke_demo_cache, empty_store) -> Path:
    """A fresh data directory holding a copy of the smoke demos and pretrained openvla weights
    and an empty MLflow store (runs never leak between tests)."""
    h = _fresh_home(tmp_path / "home", empty_store, monkeypatch)
    for part in ("demos", "pretrained"):
        shutil.copytree(smoke_demo_cache / part, h / part)
    return h


def trained_home(path: Path, smoke_demo_cache: Path, empty_store: Path, methods: tuple[str, ...], *args: str) -> Path:
    """A data directory (for a module fixture) with the smoke demos and pretrained weights and one
    finished smoke cell per method of ``methods`` (``harness run --method m *args``), run in this
    process: a subprocess would pay its imports again for the same numbers."""
    path.mkdir(parents=True)
    shutil.copyfile(empty_store, path / "mlflow.db")
    for part in ("demos", "pretrained"):
        shutil.copytree(smoke_demo_cache / part, path / part)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HARNESS_HOME", str(path))
        for method in methods:
            assert run_cli("run", "--method", method, *args) == 0, method
    return path


@pytest.fixture
def empty_home(tmp_path, monkeypatch, empty_store) -> Path:
    """A fresh data directory with nothing in it but an empty MLflow store."""
    return _fresh_home(tmp_path / "empty-home", empty_store, monkeypatch)


def run_cli(*args: str) -> int:
    from harness.cli import main

    return main(list(args))


def harness_subprocess(*args: str, env_extra: dict | None = None, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run(
        [sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, env=env, cwd=REPO, **kw
    )


def tracker():
    from harness.api.paths import data_dir
    from harness.tracking.store import Tracker

    return Tracker(data_dir())


def checkpoint_step(home: Path, pattern: str = "checkpoints/*/*/last.pt") -> int:
    """The step of the newest readable training checkpoint under ``home`` (0: none yet); a
    pretraining's are under ``checkpoints/pretrain/*/*/*/last.pt``."""
    import torch

    steps = []
    for p in home.glob(pattern):
        try:
            steps.append(torch.load(p, weights_only=True)["step"])
        except Exception:  # being written
            pass
    return max(steps, default=0)


def interrupt_cell(home: Path, args: list[str], at_step: int, sig: int) -> tuple[int, str]:
    """Run ``harness <args>`` in a subprocess that receives ``sig`` (SIGINT or SIGTERM) right after its
    training step ``at_step`` (harness.faults: the process signals itself at that step, so a fast or a
    starved cell is interrupted at the same place); return its exit code and stderr."""
    name = {signal.SIGINT: "INT", signal.SIGTERM: "TERM"}[sig]
    env = dict(os.environ, HARNESS_INTERRUPT_AFTER_STEP=str(at_step), HARNESS_INTERRUPT_SIGNAL=name)
    proc = subprocess.run(
        [sys.executable, "-m", "harness.cli", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        timeout=900,
    )
    return proc.returncode, proc.stderr


def expert_episode(suite, env, task, init_index: int) -> dict:
    """One episode of ``suite``'s expert in ``env`` from demo initial state ``init_index``; the last
    step's info (``is_success``)."""
    obs, _ = env.reset(options={"init_index": init_index, "split": "demo"})
    expert = suite.expert(task)
    expert.reset(env)
    for _ in range(task.max_episode_steps):
        obs, _, term, trunc, info = env.step(expert.act(env, obs))
        if term or trunc:
            break
    return info
