"""The example plug-in package under examples/ (a method and a suite), installed with pip as a user
would, listed, and run end to end at the smoke profile."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, harness_subprocess, tracker

EXAMPLE = REPO / "examples" / "harness-plugin-example"


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    # built from a copy: a build leaves build/ and *.egg-info beside its sources, stale next time
    source = tmp_path_factory.mktemp("source") / EXAMPLE.name
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = tmp_path_factory.mktemp("site")
    pip = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index"]
    done = subprocess.run([*pip, "--target", str(target), str(source)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    return target


def test_example_plugin_registers_its_method_and_suite(installed):
    env = {"PYTHONPATH": str(installed)}
    methods = harness_subprocess("list", "methods", env_extra=env)
    suites = harness_subprocess("list", "suites", env_extra=env)
    assert methods.returncode == 0 and suites.returncode == 0, methods.stderr + suites.stderr
    assert "topk-pseudo" in methods.stdout and "dots" in suites.stdout


def test_dots_expert_reaches_its_dot_and_the_image_shows_the_scene(installed):
    code = (
        "import numpy as np, harness_example.dots as d\n"
        "s = d.DotsSuite(); ok = 0\n"
        "for t in s.tasks():\n"
        "    env, ex = s.make_env(t, 32), s.expert(t)\n"
        "    for i in range(5):\n"
        "        obs, info = env.reset(options={'init_index': i, 'split': 'demo'}); ex.reset(env)\n"
        "        for _ in range(t.max_episode_steps):\n"
        "            obs, r, done, trunc, info = env.step(ex.act(env, obs))\n"
        "            if done or trunc: break\n"
        "        ok += info['is_success']\n"
        "img = obs['images']['top']\n"
        "assert img.shape == (32, 32, 3) and len(np.unique(img.reshape(-1, 3), axis=0)) >= 4\n"
        "print(ok)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**__import__("os").environ, "PYTHONPATH": f"{installed}:{REPO}"},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.strip()) == 15


@pytest.mark.slow
def test_example_plugin_cell_runs_end_to_end(installed, empty_home):
    ran = harness_subprocess(
        "run",
        "--profile",
        "smoke",
        "--method",
        "topk-pseudo",
        "--suite",
        "dots",
        "--set",
        "method.keep_fraction=0.5",
        "--set",
        "eval.episodes_per_task=2",
        env_extra={"PYTHONPATH": str(installed)},
    )
    assert ran.returncode == 0, ran.stderr[-3000:]
    runs = tracker().finished_runs()
    assert len(runs) == 1
    run = runs[0]
    assert run.data.tags["method"] == "topk-pseudo" and run.data.tags["suite"] == "dots"
    # the harness scored the plug-in's selection against the hidden actions
    assert run.data.metrics["pseudo/accept_ratio"] == pytest.approx(0.5, abs=0.05)
    assert "pseudo/selection_spearman" in run.data.metrics and 0.0 <= run.data.metrics["success_mean"] <= 1.0


@pytest.mark.slow
def test_the_plugin_method_joins_a_preset_sweep_and_its_report(installed, home, tmp_path):
    # ``home``: the session's smoke demos and pretrained openvla, which the dmc-reacher cell reuses
    env = {"PYTHONPATH": str(installed)}
    sel = ["--preset", "many-model", "--methods", "topk-pseudo", "--suites", "dmc-reacher", "--backbones", "openvla"]
    ran = harness_subprocess("sweep", *sel, "--profile", "smoke", "--seeds", "1", "--workers", "1", env_extra=env)
    assert ran.returncode == 0, ran.stderr[-3000:]
    (run,) = tracker().finished_runs()
    assert run.data.tags["method"] == "topk-pseudo"
    out = tmp_path / "report"
    rep = harness_subprocess("report", *sel, "--profile", "smoke", "--seeds", "1", "--out", str(out), env_extra=env)
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "topk-pseudo-openvla" in (out / "report.md").read_text()


@pytest.mark.slow
def test_the_example_plugin_passes_check_plugin(installed, empty_home):
    """The contract checks an author runs (`harness check-plugin`): the package's method in a cell of
    its own suite, so both plug-ins are checked by the same five cells (the dots simulator is numpy)."""
    ran = harness_subprocess(
        "check-plugin",
        "topk-pseudo",
        "--suite",
        "dots",
        "--home",
        str(empty_home),
        env_extra={"PYTHONPATH": str(installed)},
    )
    assert ran.returncode == 0, ran.stdout[-3000:] + ran.stderr[-2000:]
    for check in ("smoke cell", "same seed, same result", "kill and --resume", "hidden actions"):
        assert f"PASS  {check}:" in ran.stdout, ran.stdout


@pytest.mark.slow
def test_the_plugin_registers_a_preset_that_sweep_lists(installed, empty_home):
    env = {"PYTHONPATH": str(installed)}
    listed = harness_subprocess("list", "presets", env_extra=env)
    assert listed.returncode == 0 and "dots-study" in listed.stdout and "many-model" in listed.stdout, listed.stdout
    dry = harness_subprocess("sweep", "--preset", "dots-study", "--seeds", "2", "--dry-run", env_extra=env)
    assert dry.returncode == 0, dry.stderr[-2000:]
    for row in ("openvla-FT", "topk-pseudo", "topk-pseudo, all kept"):
        assert row in dry.stdout, dry.stdout
    assert "6 cells" in dry.stdout, dry.stdout
