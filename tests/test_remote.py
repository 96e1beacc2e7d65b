"""openpi's websocket protocol both ways: ``harness serve`` answers openpi's own client, and the
``remote`` backbone evaluates openpi's own server (and ``harness serve``) on a suite, with the same
actions and the same episodes as the policy evaluated in-process."""

from __future__ import annotations

import contextlib
import csv
import io
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, SMOKE, trained_home

# All but one test here serve or call a trained cell over a websocket (a module fixture trains it).
pytestmark = pytest.mark.slow

CELL = ["--backbone", "openvla", "--suite", "dmc-reacher", *SMOKE]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(home: Path, *args: str, env_extra: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, HARNESS_HOME=str(home), **(env_extra or {}))
    return subprocess.run(
        [sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, env=env, cwd=REPO, timeout=timeout
    )


@pytest.fixture(scope="module")
def trained(tmp_path_factory, smoke_demo_cache, empty_store) -> tuple[Path, str]:
    """A data directory holding one finished smoke cell (supervised openvla on dmc-reacher) and its run id."""
    home = trained_home(
        tmp_path_factory.mktemp("remote") / "home", smoke_demo_cache, empty_store, ("supervised",), *CELL
    )
    return home, _run_ids(home)[0]


def _runs(home: Path, status: str | None = None):
    from harness.tracking.store import Tracker

    t = Tracker(home)
    runs = t.client.search_runs([t.experiment_id], max_results=100)
    return [r for r in runs if status is None or r.info.status == status]


def _run_ids(home: Path) -> list[str]:
    return [r.info.run_id for r in _runs(home, "FINISHED")]


def _episodes(home: Path, run_id: str) -> list[dict]:
    from harness.tracking.store import Tracker

    t = Tracker(home)
    with contextlib.ExitStack() as stack:
        import tempfile

        tmp = stack.enter_context(tempfile.TemporaryDirectory())
        path = t.artifact(t.client.get_run(run_id), "episodes.csv", tmp)
        return list(csv.DictReader(io.StringIO(path.read_text())))


@contextlib.contextmanager
def _process(cmd: list[str], home: Path, ready: str, env_extra: dict | None = None):
    env = dict(os.environ, HARNESS_HOME=str(home), **(env_extra or {}))
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
            lines.append(line)
            if ready in line:
                break
        else:
            raise AssertionError("server did not start: " + "".join(lines))
        assert proc.poll() is None, "".join(lines)
        yield proc, lines
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()


@contextlib.contextmanager
def harness_serve(home: Path, source: str, *extra: str, env_extra: dict | None = None):
    port = _free_port()
    cmd = [sys.executable, "-m", "harness.cli", "serve", source, "--port", str(port), *extra]
    with _process(cmd, home, "serving ", env_extra) as (proc, lines):
        yield f"ws://127.0.0.1:{port}", proc, lines


@contextlib.contextmanager
def fake_server(home: Path, kind: str, run: str | None = None):
    port = _free_port()
    cmd = [sys.executable, str(REPO / "tests" / "remote_fakes.py"), kind, str(port), *([run] if run else [])]
    with _process(cmd, home, "ready") as (proc, _):
        deadline = time.time() + 60  # openpi's server says nothing once it listens: wait for the port
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.time() < deadline and proc.poll() is None, f"{kind} server never listened"
                time.sleep(0.2)
        yield f"ws://127.0.0.1:{port}"


def _remote_cell(home: Path, url: str, *extra: str, env_extra: dict | None = None) -> subprocess.CompletedProcess:
    args = ["run", "--method", "zero-shot", "--backbone", "remote", "--suite", "dmc-reacher", *SMOKE]
    return _cli(home, *args, "--set", f"backbone.url={url}", *extra, env_extra=env_extra)


def _error_line(out: subprocess.CompletedProcess) -> str:
    lines = [s for s in out.stderr.splitlines() if s.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr[-3000:]
    return lines[0]


def test_openpi_client_gets_actions_from_harness_serve(trained):
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    home, run_id = trained
    with harness_serve(home, run_id) as (url, proc, _):
        client = WebsocketClientPolicy(url)
        meta = client.get_server_metadata()
        assert meta["action_dim"] == 2 and meta["suite"] == "dmc-reacher" and meta["backbone"] == "openvla"
        assert meta["observation_keys"] == ["observation/images/fixed", "observation/state", "prompt"]
        assert meta["normalizer"]["fitted_on"].startswith("the pretraining")
        size = meta["image_size"]
        obs = {
            "observation/images/fixed": np.zeros((size, size, 3), np.uint8),
            "observation/state": np.zeros(meta["state_dim"], np.float32),
            "prompt": meta["instructions"][0],
        }
        out = client.infer(obs)
        assert out["actions"].shape == (meta["action_horizon"], 2) and out["server_timing"]["infer_ms"] > 0
        with pytest.raises(RuntimeError, match="unknown prompt 'fly'"):
            client.infer({**obs, "prompt": "fly"})
        health = urllib.request.urlopen(url.replace("ws://", "http://") + "/healthz", timeout=10)
        assert health.status == 200
        proc.send_signal(signal.SIGTERM)  # a clean shutdown
        rest, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0 and "server stopped" in rest, rest


def test_remote_returns_the_in_process_actions_and_episodes(trained):
    """The same policy in-process and through ``harness serve`` + ``remote``: bit-identical actions
    on the same observations (batched and one request per observation), and a zero-shot cell over
    the wire gives the in-process cell's episodes, success for success and step for step."""
    import torch

    from harness.serving.policy import ServedPolicy

    home, run_id = trained
    local = ServedPolicy.load(str(_policy_dir(home, run_id)))
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    local.pin_numerics()  # as `harness serve` does
    try:
        _compare(home, run_id, local)
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)


def _compare(home, run_id, local):
    import torch

    from adapters.remote import RemoteBackbone, RemoteConfig

    rng = np.random.default_rng(0)
    size, spec = local.spec.obs.image_size, local.spec
    batch = {
        "images": torch.from_numpy(rng.integers(0, 255, (5, 1, size, size, 3), dtype=np.uint8)),
        "state": torch.from_numpy(rng.normal(size=(5, spec.obs.state_dim)).astype(np.float32)),
        "instruction": torch.tensor([0, 1, 2, 3, 4]),
    }
    with torch.no_grad():
        want = local.backbone.predict(batch, with_confidence=False).actions.numpy()
    with harness_serve(home, run_id) as (url, _, _):
        for mode in ("on", "off"):
            remote = RemoteBackbone(spec, RemoteConfig(url=url, batched=mode))
            got = remote.predict(batch, with_confidence=False).actions.numpy()
            assert np.array_equal(got, want), (mode, got, want)
        out = _remote_cell(home, url)
        assert out.returncode == 0, out.stderr[-3000:]
    remote_run = next(r for r in _runs(home, "FINISHED") if r.data.tags["backbone"].startswith("remote:"))
    assert remote_run.data.tags["backbone"] == "remote:supervised-openvla-dmc-reacher-ratio=0.5-s0"
    assert _episodes(home, remote_run.info.run_id) == _episodes(home, run_id)
    assert remote_run.data.metrics["remote/requests"] > 0 and remote_run.data.metrics["remote/reconnects"] == 0


def _policy_dir(home: Path, run_id: str) -> Path:
    from harness.tracking.store import Tracker

    t = Tracker(home)
    dst = home / "policy-dir" / run_id
    dst.mkdir(parents=True, exist_ok=True)
    run = t.client.get_run(run_id)
    for name in ("config.json", "policy.safetensors"):
        t.artifact(run, name, str(dst))
    return dst


def test_remote_evaluates_openpi_servers_own_websocket_server(trained):
    home, run_id = trained
    with fake_server(home, "harness", run_id) as url:
        out = _remote_cell(home, url, "--set", "backbone.tag=pi0-stand-in", "--set", "eval.episodes_per_task=1")
    assert out.returncode == 0, out.stderr[-3000:]
    run = next(r for r in _runs(home, "FINISHED") if r.data.tags["backbone"] == "remote:pi0-stand-in")
    assert run.data.metrics["episodes_total"] == 8 and "success_mean" in run.data.metrics


@pytest.mark.parametrize(
    "kind, extra, message",
    [
        ("slow", ["--set", "backbone.timeout_s=1"], "did not answer within backbone.timeout_s=1 s"),
        ("error", [], "failed: ValueError: boom: the policy failed on purpose"),
        ("shape", [], "returned actions of shape (4, 3) (float32); expected (chunk, 2)"),
        ("drop-always", [], "dropped again after a reconnect"),
    ],
)
def test_each_remote_failure_is_one_line_and_a_failed_run(trained, kind, extra, message):
    home, _ = trained
    before = set(_run_ids(home))
    with fake_server(home, kind) as url:
        out = _remote_cell(home, url, "--set", "eval.episodes_per_task=1", "--set", "backbone.batched=off", *extra)
    assert out.returncode == 1
    line = _error_line(out)
    assert message in line and url in line, line
    assert set(_run_ids(home)) == before  # nothing finished; the run that started ended FAILED
    failed = [r for r in _runs(home, "FAILED") if r.data.tags.get("backbone") == "remote:fake"]
    assert failed and not any("success_mean" in r.data.metrics for r in failed)


def test_an_unreachable_server_is_one_line(trained):
    home, _ = trained
    url = f"ws://127.0.0.1:{_free_port()}"
    out = _remote_cell(home, url)
    assert out.returncode == 1
    assert f"remote policy at {url} is unreachable" in _error_line(out)


def test_a_dropped_connection_is_reconnected_once(trained):
    home, _ = trained
    with fake_server(home, "drop-once") as url:
        out = _remote_cell(home, url, "--set", "eval.episodes_per_task=1", "--set", "backbone.tag=drop-once")
    assert out.returncode == 0, out.stderr[-3000:]
    run = next(r for r in _runs(home, "FINISHED") if r.data.tags["backbone"] == "remote:drop-once")
    assert run.data.metrics["remote/reconnects"] == 1


def test_serve_beyond_loopback_needs_a_key_and_checks_it(trained):
    from openpi_client.websocket_client_policy import WebsocketClientPolicy
    from websockets.exceptions import InvalidStatus

    home, run_id = trained
    port = _free_port()
    out = _cli(home, "serve", run_id, "--host", "127.0.0.2", "--port", str(port))
    assert out.returncode == 2 and "--host 127.0.0.2 lets other machines drive this policy" in _error_line(out)
    with harness_serve(home, run_id, "--host", "127.0.0.2", env_extra={"HARNESS_SERVE_API_KEY": "s3cret"}) as (
        url,
        _,
        lines,
    ):
        url = url.replace("127.0.0.1", "127.0.0.2")
        assert "s3cret" not in "".join(lines)
        with pytest.raises(InvalidStatus, match="401"):
            WebsocketClientPolicy(url)
        with pytest.raises(InvalidStatus, match="401"):
            WebsocketClientPolicy(url, api_key="wrong")
        assert WebsocketClientPolicy(url, api_key="s3cret").get_server_metadata()["action_dim"] == 2
        out = _remote_cell(home, url, "--set", "eval.episodes_per_task=1")
        assert out.returncode == 1 and "wants an API key: set $HARNESS_REMOTE_API_KEY" in _error_line(out)
        out = _remote_cell(
            home, url, "--set", "eval.episodes_per_task=1", env_extra={"HARNESS_REMOTE_API_KEY": "s3cret"}
        )
        assert out.returncode == 0, out.stderr[-3000:]
    for run in _runs(home):
        assert "s3cret" not in str(run.data.params) and "s3cret" not in str(run.data.tags)


def test_a_training_method_on_the_remote_backbone_is_one_line(empty_home):
    out = _cli(empty_home, "run", "--method", "supervised", "--backbone", "remote", "--suite", "dmc-reacher", *SMOKE)
    assert out.returncode == 2
    assert "backbone remote is evaluation-only: method supervised trains it; use --method zero-shot" in _error_line(out)


def test_a_remote_teacher_asks_for_each_frame_once_across_a_resume(trained):
    import torch

    from harness.api.registry import load_plugins
    from harness.serving.policy import ServedPolicy
    from methods.pseudoaction import PseudoActionConfig, RemoteTeacher

    load_plugins()
    home, run_id = trained
    spec = ServedPolicy.load(str(_policy_dir(home, run_id))).spec
    size = spec.obs.image_size
    batch = {
        "images": torch.zeros(6, 1, size, size, 3, dtype=torch.uint8),
        "state": torch.zeros(6, spec.obs.state_dim),
        "instruction": torch.zeros(6, dtype=torch.long),
        "traj_index": np.array([0, 0, 1, 1, 2, 2]),
        "t": np.array([0, 1, 0, 1, 0, 0]),  # the last two rows are one frame
    }
    with fake_server(home, "constant") as url:
        teacher = RemoteTeacher(spec, PseudoActionConfig(teacher_url=url))
        first = teacher.actions(batch, horizon=1)
        assert first.shape == (6, 1, 2) and len(teacher.cache) == 5
        requests = lambda t: len(t.policy._timing["roundtrip_ms"])  # noqa: E731
        asked = requests(teacher)
        assert torch.equal(teacher.actions(batch, horizon=1), first) and requests(teacher) == asked  # cached
        resumed = RemoteTeacher(spec, PseudoActionConfig(teacher_url=url))
        resumed.load(teacher.state())  # as a checkpoint carries it
        assert torch.equal(resumed.actions(batch, horizon=1), first) and requests(resumed) == 0


def test_pseudoaction_with_a_remote_teacher_labels_through_harness_serve(trained):
    home, run_id = trained
    with harness_serve(home, run_id) as (url, _, _):
        out = _cli(
            home,
            "run",
            "--method",
            "pseudoaction",
            *CELL,
            "--set",
            f"method.teacher_url={url}",
            "--set",
            "method.warmup_fraction=0",
            "--set",
            "eval.episodes_per_task=1",
        )
    assert out.returncode == 0, out.stderr[-3000:]
    run = next(r for r in _runs(home, "FINISHED") if r.data.tags["method"] == "pseudoaction")
    assert run.data.metrics["remote/labelled_frames"] > 0 and run.data.params["method.teacher_url"] == url
    assert "pseudo/action_error" in run.data.metrics  # the harness's diagnostics still score the pseudo-actions
