"""End-to-end cells on the real dm-control simulator, logged to a real MLflow store."""

import os
import signal
from pathlib import Path

import pytest
from conftest import SMOKE, checkpoint_step, interrupt_cell, run_cli, tracker

pytestmark = pytest.mark.slow  # simulators, whole cells or sweeps: `pytest -m "not slow"` skips them

ARTIFACTS = {"config.json", "protocol.json", "episodes.csv", "policy.safetensors", "videos"}


def _runs(status=None):
    t = tracker()
    runs = t.client.search_runs([t.experiment_id])
    return [r for r in runs if status is None or r.info.status == status]


def _final_metrics(run_id):
    t = tracker()
    m = t.client.get_run(run_id).data.metrics
    hist = {k: [(x.step, x.value) for x in t.client.get_metric_history(run_id, k)] for k in m if k.startswith("train/")}
    results = {k: v for k, v in m.items() if not k.endswith(("_time_s", "peak_rss_mb"))}  # machine load, not results
    return results, hist


def test_smoke_cells_log_everything_and_show_on_leaderboard(home, capsys):
    assert run_cli("run", *SMOKE, "--method", "supervised", "--seed", "0") == 0
    assert run_cli("run", *SMOKE, "--method", "pseudoaction", "--seed", "0") == 0
    out = capsys.readouterr().out
    assert "mean success" in out and "95% CI" in out
    # quiet by default: one line names the cell and the data directory; the config table waits for -v
    assert out.startswith("cell ") and "supervised / openvla / dmc-reacher" in out.splitlines()[0]
    assert "data directory: " in out.splitlines()[0] and "train.optimizer_impl" not in out
    m = _runs("FINISHED")[0].data.metrics
    assert 0.0 < m["eval_policy_time_s"] < m["eval_time_s"]

    runs = _runs("FINISHED")
    assert sorted(r.data.tags["method"] for r in runs) == ["pseudoaction", "supervised"]
    t = tracker()
    for r in runs:
        tags, metrics, params = r.data.tags, r.data.metrics, r.data.params
        for key in (
            "method",
            "backbone",
            "suite",
            "labels",
            "seed",
            "config_hash",
            "git_commit",
            "version.torch",
            "version.mujoco",
            "version.robosuite",
            "version.dm-control",
            "version.mani-skill",
            "machine.cpu",
            "machine.cores",
            "machine.torch_threads",
        ):
            assert key in tags, key
        assert tags["machine.device"] == "cpu" and int(tags["machine.cores"]) >= 1
        assert tags["suite"] == "dmc-reacher" and tags["labels"] == "ratio=0.5"
        assert params["train.steps"] == "40" and params["backbone.name"] == "openvla"
        assert "protocol.control_hz" in params
        tasks = [k for k in metrics if k.startswith("success/")]
        assert len(tasks) == 8 and 0.0 <= metrics["success_mean"] <= 1.0
        assert metrics["episodes_total"] == 16
        assert len(t.client.get_metric_history(r.info.run_id, "train/loss")) == 4  # every 10 of 40 steps
        names = {a.path for a in t.client.list_artifacts(r.info.run_id)}
        assert ARTIFACTS <= names, names
        videos = t.client.list_artifacts(r.info.run_id, "videos")
        assert len(videos) == 8 and all(v.file_size > 0 for v in videos)
        local = Path(t.client.download_artifacts(r.info.run_id, "episodes.csv"))
        lines = local.read_text().strip().splitlines()
        assert lines[0] == "task,init_index,seed,steps,success,completed" and len(lines) == 17
    pa = next(r for r in runs if r.data.tags["method"] == "pseudoaction")
    assert 0.0 <= pa.data.metrics["pseudo/action_error"] <= 2.0
    assert pa.data.metrics["pseudo/accept_ratio"] == 1.0  # no threshold by default
    history = tracker().client.get_metric_history(pa.info.run_id, "pseudo/action_error")
    assert [m.step for m in history] == [20, 40]  # at the checkpoint after warm-up, and at the end

    assert run_cli("leaderboard") == 0
    table = capsys.readouterr().out
    assert "pseudoaction" in table and "supervised" in table and "dmc-reacher" in table
    assert run_cli("leaderboard", "--format", "csv") == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith(
        "method,peft,backbone,suite,variant,eval_split,labels,profile,overrides,config,seeds,"
        "success_mean,ci_low,ci_high"
    )
    assert len(lines) == 3
    methods = {line.split(",")[0] for line in lines[1:]}  # plain registered names, the profile a column
    assert methods == {"supervised", "pseudoaction"} and all(line.split(",")[7] == "smoke" for line in lines[1:])
    for fmt in ("md", "html", "latex"):
        target = home / f"board.{fmt}"
        assert run_cli("leaderboard", "--format", fmt, "--out", str(target)) == 0
        assert "supervised" in target.read_text()
    assert run_cli("leaderboard", "--format", "xml") == 2

    # determinism: the same config and seed give identical metrics
    assert run_cli("run", *SMOKE, "--method", "pseudoaction", "--seed", "0") == 0
    pas = [r for r in _runs("FINISHED") if r.data.tags["method"] == "pseudoaction"]
    assert len(pas) == 2
    a, b = (_final_metrics(r.info.run_id) for r in pas)
    assert a == b
    # the leaderboard counts a repeated cell once
    capsys.readouterr()
    assert run_cli("leaderboard", "--format", "csv") == 0
    rows = capsys.readouterr().out.strip().splitlines()[1:]
    assert all(row.split(",")[10] == "1" for row in rows)


# semivla: its checkpoint carries the h(.) cache; 120 steps put the kill at 80 past pseudoaction's frozen
# teacher (step 48) and in semivla's third stage (teacher updates from step 72)
@pytest.mark.parametrize("method", ["pseudoaction", "semivla"])
def test_killed_cell_resumes_to_the_same_metrics(home, method):
    args = [
        "run",
        *SMOKE,
        "--method",
        method,
        "--set",
        "train.steps=120",
        "--set",
        "train.checkpoint_every=40",
        "--set",
        "eval.episodes_per_task=1",
    ]
    code, err = interrupt_cell(home, args, 80, signal.SIGTERM)
    at_kill = checkpoint_step(home)
    assert code == 130, err[-2000:]
    assert 80 <= at_kill < 120
    killed = _runs("KILLED")
    assert len(killed) == 1 and not _runs("FINISHED")

    assert run_cli(*args, "--resume") == 0
    resumed = _runs("FINISHED")
    assert len(resumed) == 1 and resumed[0].info.run_id == killed[0].info.run_id  # the same MLflow run

    assert run_cli(*args) == 0  # an uninterrupted run of the same cell
    fresh = [r for r in _runs("FINISHED") if r.info.run_id != killed[0].info.run_id]
    assert len(fresh) == 1
    assert _final_metrics(resumed[0].info.run_id) == _final_metrics(fresh[0].info.run_id)
    # the resumed run's times are its working time over both attempts: training includes the
    # killed attempt's steps (carried in the checkpoint), and the cell time holds the training
    m = resumed[0].data.metrics
    assert 0 < m["train_time_s"] <= m["cell_time_s"]
    # the last attempt's CPU seconds (evaluation workers included) fit in its wall time on the cores
    assert 0 < m["cpu_time_s"] <= m["attempt_time_s"] * os.cpu_count() and m["attempt_time_s"] <= m["cell_time_s"]


def test_failures_end_failed_and_bad_input_logs_nothing(home, monkeypatch, capsys):
    import harness.experiments.cell as cell

    def boom(*a, **k):
        raise RuntimeError("simulated crash in evaluation")

    monkeypatch.setattr(cell, "evaluate", boom)
    with pytest.raises(RuntimeError):
        run_cli("run", *SMOKE, "--set", "train.steps=2")
    assert [r.info.status for r in _runs()] == ["FAILED"]
    monkeypatch.undo()
    monkeypatch.setenv("HARNESS_HOME", str(home))

    for bad in (
        ["--label-ratio", "0"],
        ["--label-ratio", "1.5"],
        ["--shots", "0"],
        ["--set", "train.steps=-1"],
        ["--set", "eval.episodes_per_task=0"],
        ["--set", "nonsense"],
        ["--shots", "99"],
        ["--method", "nope"],
        ["--label-ratio", "0.5", "--shots", "2"],
        ["--variant", "fog"],
        ["--set", "data.tasks=nowhere"],
    ):
        capsys.readouterr()
        code = run_cli("run", *SMOKE, *bad)
        err = capsys.readouterr().err.strip().splitlines()
        assert code != 0 and len(err) == 1 and err[0].startswith("error:"), (bad, err)
    assert not _runs("FINISHED")


def test_unwritable_data_directory(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("HARNESS_HOME", str(blocker / "home"))
    assert run_cli("run", *SMOKE) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not writable" in err[0] and "HARNESS_HOME" in err[0]


@pytest.mark.parametrize("method", ["meanteacher", "fixmatch", "semivla", "idm-pseudo", "lam-pseudo", "lara-align"])
def test_semi_supervised_methods_run_a_smoke_cell(home, method):
    assert (
        run_cli(
            "run", *SMOKE, "--method", method, "--set", "eval.episodes_per_task=1", "--set", "eval.videos_per_task=0"
        )
        == 0
    )
    (run,) = _runs("FINISHED")
    m = run.data.metrics
    assert run.data.tags["method"] == method and 0.0 <= m["success_mean"] <= 1.0
    if method == "lara-align":  # aligns features, makes no pseudo-actions
        assert "pseudo/action_error" not in m and "lam/perplexity" in m
    else:
        assert 0.0 <= m["pseudo/accept_ratio"] <= 1.0 and m["pseudo/action_error"] >= 0.0
    if method == "semivla":
        for key in (
            "reliability/vl",
            "reliability/act",
            "reliability/temp",
            "bpa/rho_sem",
            "bpa/rho_act",
            "bpa/skipped",
            "reliability/action_sensitivity",
        ):
            assert key in m, key
        # a BPA step that accepted nothing leaves the teacher (rho 0) and has no deviation to log
        assert m["bpa/skipped"] == 1.0 or "bpa/deviation" in m
    if method in ("fixmatch", "semivla"):  # they filter by a per-frame score: its selection quality is logged
        for key in ("pseudo/selection_spearman", "pseudo/selection_auroc"):
            assert key in m, key
        assert "selection.png" in {a.path for a in tracker().client.list_artifacts(run.info.run_id)}


@pytest.mark.parametrize("backbone", ["openvla-oft", "octo", "pi0", "pi0-fast", "gr00t"])
def test_every_backbone_runs_a_supervised_smoke_cell(home, backbone):
    assert (
        run_cli(
            "run",
            *SMOKE,
            "--backbone",
            backbone,
            "--set",
            "eval.episodes_per_task=1",
            "--set",
            "eval.videos_per_task=0",
        )
        == 0
    )
    (run,) = _runs("FINISHED")
    assert run.data.tags["backbone"] == backbone and 0.0 <= run.data.metrics["success_mean"] <= 1.0


def test_pretrained_checkpoint_is_cached_and_zero_shot_evaluates_it(home, capsys):
    from harness.api.paths import data_dir
    from harness.tracking.store import Tracker

    args = ["run", *SMOKE, "--set", "eval.episodes_per_task=1", "--set", "eval.videos_per_task=0"]
    assert run_cli(*args, "--method", "zero-shot") == 0
    out = capsys.readouterr().out
    assert "pretrained: cached" in out and "pretraining it" not in out  # the session fixture made it
    assert run_cli(*args, "--backbone", "pi0-fast") == 0  # a backbone without a checkpoint: pretrained now
    assert "pretraining it on 8 source tasks" in capsys.readouterr().out
    runs = {r.data.tags["method"] + "/" + r.data.tags["backbone"]: r for r in _runs("FINISHED")}
    assert set(runs) == {"zero-shot/openvla", "supervised/pi0-fast"}
    assert all(r.data.tags["pretrained"] != "none" for r in runs.values())
    assert runs["zero-shot/openvla"].data.metrics.get("train_time_s", 0.0) < 1.0  # nothing trained
    pre = Tracker(data_dir(), experiment="vla-harness-pretrain")
    pre_runs = pre.finished_runs()
    assert [r.data.tags["backbone"] for r in pre_runs] == ["pi0-fast"]
    assert "train/loss" in pre_runs[0].data.metrics  # pretraining logs through the cells' training loop
    capsys.readouterr()
    assert run_cli("pretrain", *SMOKE, "--backbone", "pi0-fast") == 0  # the subcommand finds the same key
    assert "pretrained pi0-fast on dmc-reacher" in capsys.readouterr().out
    assert len(pre.finished_runs()) == 1
    assert run_cli(*args, "--method", "zero-shot", "--set", "pretrain.use=false") == 2
    assert "pretrain.use=false" in capsys.readouterr().err


@pytest.mark.parametrize("peft", ["linear-probe", "adapter", "lora", "qlora", "selective-lora"])
def test_every_peft_strategy_runs_a_smoke_cell(home, peft):
    assert (
        run_cli("run", *SMOKE, "--peft", peft, "--set", "eval.episodes_per_task=1", "--set", "eval.videos_per_task=0")
        == 0
    )
    (run,) = _runs("FINISHED")
    m = run.data.metrics
    assert run.data.tags["peft"] == peft and 0 < m["trainable_ratio"] < 1 and m["peak_rss_mb"] > 0
    assert m["model_mb"] > 0


def test_trunk_options_run_a_smoke_cell_together(home):
    """ImageNet MobileNetV2, MiniLM instructions, a 2-frame window and temporal ensembling, end to end."""
    assert (
        run_cli(
            "run",
            *SMOKE,
            "--backbone",
            "octo",
            "--set",
            "backbone.vision=mobilenet-v2",
            "--set",
            "backbone.language=minilm",
            "--set",
            "backbone.obs_window=2",
            "--set",
            "backbone.temporal_ensemble=true",
            "--set",
            "eval.episodes_per_task=1",
            "--set",
            "eval.videos_per_task=0",
        )
        == 0
    )
    (run,) = _runs("FINISHED")
    p = run.data.params
    assert (p["backbone.vision"], p["backbone.language"], p["backbone.obs_window"]) == ("mobilenet-v2", "minilm", "2")
    assert 0.0 <= run.data.metrics["success_mean"] <= 1.0


def test_a_calvin_style_smoke_cell_logs_the_average_length(home, capsys):
    # One chain, two demonstrations cut per sub-task, no pretraining (its 12 source tasks would
    # roll the expert 24 more times): the metrics a chain suite adds, and the episodes' counts.
    import csv

    assert (
        run_cli(
            "run",
            *SMOKE,
            "--suite",
            "calvin-style",
            "--set",
            "data.tasks=chain-0",
            "--set",
            "pretrain.use=false",
            "--set",
            "data.demos_per_task=2",
            "--set",
            "eval.videos_per_task=0",
        )
        == 0
    )
    assert "average length" in capsys.readouterr().out
    (run,) = _runs("FINISHED")
    m = run.data.metrics
    assert 0.0 <= m["avg_len"] <= 5.0 and m["avg_len_ci_low"] <= m["avg_len"] <= m["avg_len_ci_high"]
    assert [m[f"chain_success/{k}"] for k in range(1, 6)] == sorted(
        (m[f"chain_success/{k}"] for k in range(1, 6)), reverse=True
    )
    assert sum(m[f"completed/chain-0/{k}"] for k in range(6)) == m["episodes/chain-0"]
    path = tracker().artifact(run, "episodes.csv", str(home))
    with open(path) as f:
        assert all(0 <= int(r["completed"]) <= 5 for r in csv.DictReader(f))
    from harness.api.registry import SUITES
    from harness.data.demos import load

    trajs, _ = load(Path(run.data.params["data.demo_file"]))
    chain = SUITES.get("calvin-style").cls().task("chain-0")
    assert len(trajs) == 2 * 5 and [t.instruction for t in trajs[:5]] == list(chain.subtasks)  # one per sub-task


def test_an_explicit_cpu_device_is_the_default_run(home):
    args = ["run", *SMOKE, "--set", "eval.episodes_per_task=1", "--set", "eval.videos_per_task=0"]
    assert run_cli(*args) == 0
    assert run_cli(*args, "--device", "cpu") == 0
    a, b = sorted(_runs("FINISHED"), key=lambda r: r.info.start_time)
    assert a.data.tags["config_hash"] == b.data.tags["config_hash"]
    assert _final_metrics(a.info.run_id) == _final_metrics(b.info.run_id)
    assert b.data.params["train.device"] == "cpu"
