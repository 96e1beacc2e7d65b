"""Robustness variants: every simulated suite offers them all (the real LIBERO suites
``unseen-task``, ``lighting`` and ``camera`` only: the harness leaves LIBERO's assets as the
benchmark has them); each perturbs evaluation only, reproducibly."""

import numpy as np
import pytest
from conftest import SMOKE, run_cli, tracker

from harness.api.registry import SUITES, load_plugins
from suites.variants import PERTURBATIONS, VARIANTS

pytestmark = pytest.mark.slow  # simulators, whole cells or sweeps: `pytest -m "not slow"` skips them

load_plugins()
# One suite per simulator back end: the perturbation code is per simulator, not per suite.
BACKENDS = ["dmc-reacher", "libero-goal", "simpler-pick"]


def test_every_suite_offers_every_variant_and_refuses_others():
    from harness.api.errors import UsageError

    for entry in SUITES:
        suite = entry.cls()
        if getattr(suite, "real_libero", False):
            assert suite.variants() == ("unseen-task", "lighting", "camera")
            with pytest.raises(UsageError, match="unknown variant 'distractor'.*valid: unseen-task, lighting, camera$"):
                suite.check_variant("distractor")
        else:
            assert suite.variants() == VARIANTS
        held = suite.heldout_tasks()
        assert 1 <= len(held) < len(suite.tasks()) and all(t in suite.tasks() for t in held)
        with pytest.raises(UsageError, match="unknown variant 'fog'.*valid: unseen-task"):
            suite.check_variant("fog")


@pytest.mark.parametrize("name", BACKENDS)
def test_perturbations_change_the_picture_reproducibly(name):
    suite = SUITES.get(name).cls()
    task = suite.tasks()[0]
    cam = suite.obs_spec(32).cameras[0]
    plain = suite.make_env(task, 32)
    try:
        base = [plain.reset(options={"init_index": i})[0] for i in (0, 1)]
    finally:
        plain.close()
    for variant in PERTURBATIONS:
        env = suite.make_env(task, 32, variant=variant)
        try:
            a, _ = env.reset(options={"init_index": 0})
            b, _ = env.reset(options={"init_index": 1})
            again, _ = env.reset(options={"init_index": 0})
        finally:
            env.close()
        np.testing.assert_array_equal(a["images"][cam], again["images"][cam])  # reproducible from the index
        assert not np.array_equal(a["images"][cam], base[0]["images"][cam]), variant  # it changes what is seen
        assert not np.array_equal(a["images"][cam], b["images"][cam]), variant  # and differs between episodes
        np.testing.assert_allclose(a["state"], base[0]["state"], atol=1e-6)  # not the robot's initial state


def test_unseen_task_cell_trains_without_and_evaluates_only_held_out_tasks(home):
    assert run_cli("run", *SMOKE, "--variant", "unseen-task") == 0
    t = tracker()
    (run,) = t.client.search_runs([t.experiment_id])
    held = {tk.id for tk in SUITES.get("dmc-reacher").cls().heldout_tasks()}
    evaluated = {k[len("success/") :] for k in run.data.metrics if k.startswith("success/")}
    assert run.data.tags["variant"] == "unseen-task" and evaluated == held
    trained = set(run.data.params["data.train_tasks"].split(","))
    assert (
        trained and not trained & held and trained | held == {tk.id for tk in SUITES.get("dmc-reacher").cls().tasks()}
    )
    assert run.data.params["eval.variant"] == "unseen-task"
    local = t.client.download_artifacts(run.info.run_id, "episodes.csv")
    tasks_in_csv = {line.split(",")[0] for line in open(local).read().strip().splitlines()[1:]}
    assert tasks_in_csv == held


def test_variant_is_its_own_leaderboard_column(home, capsys):
    assert run_cli("run", *SMOKE, "--variant", "lighting", "--set", "eval.episodes_per_task=1") == 0
    capsys.readouterr()
    assert run_cli("leaderboard", "--format", "csv") == 0
    out = capsys.readouterr().out
    assert "dmc-reacher,lighting" in out
