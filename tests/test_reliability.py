"""Many cells on one store, checkpoints that cannot run code, nothing that fails silently."""

import os
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import REPO, SMOKE, checkpoint_step, harness_subprocess, interrupt_cell, run_cli, tracker

sys.path.insert(0, str(REPO / "benchmarks"))
import concurrent_cells  # noqa: E402

pytestmark = pytest.mark.slow  # simulators, whole cells or sweeps: `pytest -m "not slow"` skips them


def test_four_cells_at_once_on_a_fresh_data_directory_all_finish_and_the_directory_can_move(tmp_path):
    # Fresh: no store, no demos, no pretrained weights: every cell races to make each of them.
    result = concurrent_cells.run(4, tmp_path / "fresh")
    assert result["finished"] == 4 and result["lost"] == 0, result["failed_logs"]
    assert result["leaderboard_rows"] == 1 and result["seeds_counted"] == 4

    # The data directory moved elsewhere still finds every run's artifacts under its new place.
    moved = tmp_path / "moved"
    shutil.move(tmp_path / "fresh", moved)
    from harness.tracking.store import Tracker

    t = Tracker(moved)
    runs = t.finished_runs()
    assert len(runs) == 4
    for run in runs:
        path = t.artifact(run, "episodes.csv", str(tmp_path))
        assert path.is_file() and moved in path.parents


def test_four_cells_at_once_against_a_fresh_server_all_finish(tmp_path, smoke_demo_cache):
    home = tmp_path / "server-home"
    home.mkdir()
    for part in ("demos", "pretrained"):  # the race under test here is the server's store
        shutil.copytree(smoke_demo_cache / part, home / part)
    result = concurrent_cells.run(4, home, server=True)
    assert result["finished"] == 4 and result["lost"] == 0, result["failed_logs"]
    assert result["seeds_counted"] == 4


class _Payload:
    """Unpickling this runs a shell command: what a crafted checkpoint would carry."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_checkpoint_fails_to_load_and_runs_nothing(tmp_path):
    from harness.training import checkpoint

    marker = tmp_path / "pwned"
    d = tmp_path / "ckpt"
    d.mkdir()
    torch.save({"step": 40, "evil": _Payload(marker)}, d / "last.pt")
    lines = []
    with pytest.raises(checkpoint.CheckpointError, match="last.pt"):
        checkpoint.load(d, lines.append)
    assert not marker.exists()
    assert any("skipping" in line and "last.pt" in line for line in lines)


def test_a_corrupt_last_checkpoint_falls_back_saying_so_and_two_corrupt_ones_stop(tmp_path):
    from harness.training import checkpoint

    d = tmp_path / "ckpt"
    checkpoint.save({"step": 20, "w": torch.ones(3)}, d)
    checkpoint.save({"step": 40, "w": torch.ones(3)}, d)
    assert checkpoint.load(d, lambda s: None)["step"] == 40
    (d / "last.pt").write_bytes(b"\x00garbage")
    lines = []
    assert checkpoint.load(d, lines.append)["step"] == 20
    assert any("skipping" in s and "last.pt" in s for s in lines) and any(
        "using" in s and "last_bak.pt" in s for s in lines
    )
    (d / "last_bak.pt").write_bytes(b"also garbage")
    with pytest.raises(checkpoint.CheckpointError, match="no usable checkpoint"):
        checkpoint.load(d, lambda s: None)
    assert checkpoint.load(tmp_path / "none", lambda s: None) is None  # nothing saved yet: start at step 0


def test_resume_with_every_checkpoint_corrupt_stops_with_one_line(home, capsys):
    args = ["run", *SMOKE, "--set", "train.steps=40", "--set", "eval.episodes_per_task=1"]
    assert run_cli(*args) == 0
    t = tracker()
    run_id = t.client.search_runs([t.experiment_id])[0].info.run_id
    t.client.update_run(run_id, status="KILLED")  # as if it had been interrupted
    for p in home.glob("checkpoints/*/*/last*.pt"):
        p.write_bytes(b"damaged")
    capsys.readouterr()
    assert run_cli(*args, "--resume") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no usable checkpoint" in err[0] and "last.pt" in err[0], err
    assert t.client.get_run(run_id).info.status != "FINISHED"


def test_sigint_then_resume_logs_every_step_once(home):
    args = [
        "run",
        *SMOKE,
        "--set",
        "train.steps=200",
        "--set",
        "train.checkpoint_every=40",
        "--set",
        "eval.episodes_per_task=1",
    ]
    code, err = interrupt_cell(home, args, 47, signal.SIGINT)  # some steps past the checkpoint at 40
    assert code == 130, err[-2000:]
    t = tracker()
    (run,) = t.client.search_runs([t.experiment_id])
    assert run.info.status == "KILLED"
    at_kill = checkpoint_step(home)
    assert at_kill == 40
    logged = [m.step for m in t.client.get_metric_history(run.info.run_id, "train/loss")]
    assert max(logged, default=0) <= at_kill  # nothing past the last checkpoint was flushed (step 40 was)

    assert run_cli(*args, "--resume") == 0
    steps = [m.step for m in t.client.get_metric_history(run.info.run_id, "train/loss")]
    assert sorted(steps) == list(range(10, 201, 10))  # every logged step exactly once


def test_a_store_that_is_not_a_database_stops_before_any_work(tmp_path, monkeypatch, capsys):
    home = tmp_path / "home"
    home.mkdir()
    (home / "mlflow.db").write_bytes(os.urandom(4096))
    monkeypatch.setenv("HARNESS_HOME", str(home))
    capsys.readouterr()
    assert run_cli("run", *SMOKE) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(home / "mlflow.db") in err[0], err
    assert not (home / "demos").exists()  # failed before building anything
    capsys.readouterr()
    assert run_cli("leaderboard") == 1
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_negative_seed_is_one_line_even_with_print_config(empty_home):
    for extra in ([], ["--print-config"]):
        r = harness_subprocess("run", *SMOKE, "--seed", "-1", *extra)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and lines[-1] == "error: seed -1 must be >= 0", r.stderr[-1500:]
        assert not any("Traceback" in line for line in lines)


def test_report_on_an_empty_store_leaves_no_folder(empty_home, capsys):
    assert run_cli("report", "--preset", "headroom") == 2
    assert not (empty_home / "reports").exists()


def test_damage_inside_a_cached_demo_file_is_caught_and_regenerated(tmp_path):
    from harness.api.registry import SUITES, load_plugins
    from harness.data import demos

    load_plugins()
    suite = SUITES.get("dmc-point-mass").cls()
    tasks = suite.tasks()[:1]
    trajs, _, path = demos.build_or_load(suite, tasks, 1, 16, tmp_path, log=lambda s: None)
    original = trajs[0].actions.copy()
    raw = bytearray(path.read_bytes())
    # Overwrite bytes inside the (uncompressed) actions dataset: HDF5 reads it back without error.
    with __import__("h5py").File(path, "r") as f:
        offset = f["data/demo_0/actions"].id.get_offset()
    raw[offset : offset + 16] = np.full(4, 1e30, np.float32).tobytes()
    path.write_bytes(bytes(raw))
    with __import__("h5py").File(path, "r") as f:
        assert not np.array_equal(f["data/demo_0/actions"][()], original)  # damage HDF5 does not notice
    lines = []
    trajs, _, _ = demos.build_or_load(suite, tasks, 1, 16, tmp_path, log=lines.append)
    assert any("checksum" in s and "regenerating" in s for s in lines), lines
    assert np.array_equal(trajs[0].actions, original)


def test_the_writability_probe_does_not_race_between_processes(tmp_path, monkeypatch):
    # Many processes checking one data directory at once: each must see it writable.
    import multiprocessing as mp

    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "home"))
    ctx = mp.get_context("spawn")
    with ctx.Pool(4) as pool:
        results = pool.map(_probe_many, range(4))
    assert all(results), results
    assert not list((tmp_path / "home").glob(".write-test*"))  # no probe left behind


def _probe_many(_: int) -> bool:
    from harness.api.errors import HarnessError
    from harness.api.paths import data_dir

    try:
        for _ in range(300):
            data_dir()
    except HarnessError:
        return False
    return True


PRETRAIN_CKPT = "checkpoints/pretrain/*/*/*/last.pt"


def test_killed_pretraining_resumes_to_the_same_weights(home, tmp_path, monkeypatch):
    import subprocess
    import time

    from safetensors.torch import load_file

    args = [
        "pretrain",
        *SMOKE,
        "--backbone",
        "pi0",
        "--set",
        "pretrain.steps=160",
        "--set",
        "train.checkpoint_every=20",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *args],
        cwd=REPO,
        env=dict(os.environ),
        stderr=subprocess.PIPE,
        text=True,
        stdout=subprocess.DEVNULL,
    )
    deadline = time.time() + 240
    while checkpoint_step(home, PRETRAIN_CKPT) < 40 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    at_kill = checkpoint_step(home, PRETRAIN_CKPT)
    assert 40 <= at_kill < 160 and not list(home.glob("pretrained/pi0/*/*.safetensors"))

    resumed = harness_subprocess(*args)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"resume: continuing from the checkpoint at step {at_kill}" in resumed.stdout
    assert not list(home.glob("checkpoints/pretrain/*/*/*/last.pt"))  # done: nothing left to resume
    (weights,) = home.glob("pretrained/pi0/*/*.safetensors")

    fresh = tmp_path / "fresh"
    shutil.copytree(home / "demos", fresh / "demos")
    monkeypatch.setenv("HARNESS_HOME", str(fresh))
    uninterrupted = harness_subprocess(*args, env_extra={"HARNESS_HOME": str(fresh)})
    assert uninterrupted.returncode == 0, uninterrupted.stderr[-2000:]
    (again,) = fresh.glob("pretrained/pi0/*/*.safetensors")
    a, b = load_file(str(weights)), load_file(str(again))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _full_disk_after(nbytes: int):
    """A ``torch.save`` that writes ``nbytes`` of the file, then fails as a full disk does."""
    import errno

    def save(obj, f, *a, **kw):
        with open(f, "wb") as out:
            out.write(b"\x00" * nbytes)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(f))

    return save


def test_a_full_disk_mid_checkpoint_keeps_the_previous_one_and_says_which_disk(tmp_path, monkeypatch):
    from harness.api.files import DiskError, mount_point
    from harness.training import checkpoint

    d = tmp_path / "ckpt"
    checkpoint.save({"step": 20, "w": torch.ones(3)}, d)
    checkpoint.save({"step": 40, "w": torch.full((3,), 2.0)}, d)
    monkeypatch.setattr(torch, "save", _full_disk_after(100))
    with pytest.raises(DiskError) as exc:
        checkpoint.save({"step": 60, "w": torch.zeros(3)}, d)
    msg = str(exc.value)
    assert "\n" not in msg and "No space left on device" in msg and f"disk at {mount_point(d)}" in msg, msg
    assert sorted(p.name for p in d.iterdir()) == ["last.pt", "last_bak.pt"]  # no half-written file left
    monkeypatch.undo()
    state = checkpoint.load(d, lambda s: None)
    assert state["step"] == 40 and torch.equal(state["w"], torch.full((3,), 2.0))


def test_a_full_disk_mid_run_fails_the_run_in_one_line_and_a_resume_goes_on(home, monkeypatch, capsys):
    from harness.training import checkpoint

    real, calls = torch.save, []

    def save(obj, f, *a, **kw):
        calls.append(obj.get("step"))
        if len(calls) == 2:  # the second checkpoint hits a full disk
            return _full_disk_after(64)(obj, f)
        return real(obj, f, *a, **kw)

    monkeypatch.setattr(torch, "save", save)
    args = ["run", *SMOKE, "--set", "train.steps=40", "--set", "eval.episodes_per_task=1"]
    assert run_cli(*args) == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and "train supervised" not in ln]
    assert len(err) == 1 and "No space left on device on the disk at" in err[0] and "last.pt" in err[0], err
    t = tracker()
    (run,) = t.client.search_runs([t.experiment_id])
    assert run.info.status == "FAILED"
    (ckpt_dir,) = {p.parent for p in home.glob("checkpoints/*/*/last.pt")}
    assert checkpoint.load(ckpt_dir, lambda s: None)["step"] == calls[0]  # the previous checkpoint loads
    assert not list(ckpt_dir.glob("*.tmp*"))
    monkeypatch.setattr(torch, "save", real)
    assert run_cli(*args, "--resume") == 0
    assert t.client.get_run(run.info.run_id).info.status == "FINISHED"


def _cpu_has_avx2() -> bool:
    try:
        return " avx2 " in f" {open('/proc/cpuinfo').read().replace(chr(10), ' ')} "
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not _cpu_has_avx2(), reason="two kernel sets to tell apart need a CPU with AVX2")
def test_portable_kernels_give_two_machines_the_same_numbers(home, tmp_path):
    """The same smoke cell on two "machines" (ATEN_CPU_CAPABILITY=avx2 and =default set outside, as
    two CPUs would pick): different numbers with native kernels, identical with portable ones."""
    import hashlib

    from harness.tracking.store import Tracker

    def cell(machine: str, kernels: str) -> tuple[list[float], str, dict]:
        h = tmp_path / f"{machine}-{kernels}"
        shutil.copytree(home, h)
        env = {"HARNESS_HOME": str(h), "ATEN_CPU_CAPABILITY": machine, "MUJOCO_GL": "egl"}
        # one task: the numbers compared are the losses and the weights, so evaluation is kept to one episode
        args = ["run", *SMOKE, "--set", "train.steps=20", "--set", "data.tasks=upper-left-close"]
        args += ["--set", "eval.episodes_per_task=1", "--set", "eval.videos_per_task=0"]
        done = harness_subprocess(*args, "--set", f"train.cpu_kernels={kernels}", env_extra=env)
        assert done.returncode == 0, done.stderr[-3000:]
        t = Tracker(h)
        (run,) = t.finished_runs()
        losses = [m.value for m in t.client.get_metric_history(run.info.run_id, "train/loss")]
        (weights,) = h.glob("artifacts/**/policy.safetensors")
        return losses, hashlib.sha256(weights.read_bytes()).hexdigest(), run.data.tags

    native = {m: cell(m, "native") for m in ("avx2", "default")}
    portable = {m: cell(m, "portable") for m in ("avx2", "default")}
    assert native["avx2"][2]["machine.cpu_capability"] == "AVX2"
    assert native["default"][2]["machine.cpu_capability"] == "DEFAULT"
    assert native["avx2"][:2] != native["default"][:2]  # what two CPUs do to one seed today
    assert portable["avx2"][:2] == portable["default"][:2]  # the losses and the weights, bit for bit
    for _, _, tags in portable.values():
        assert tags["machine.cpu_kernels"] == "portable" and tags["machine.mkl_cbwr"] == "COMPATIBLE"
        assert tags["config_hash"] != native["avx2"][2]["config_hash"]  # never mixed with native runs
