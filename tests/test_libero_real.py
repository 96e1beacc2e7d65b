"""The real LIBERO suites: LIBERO's tasks, language, limits and official initial states, offline."""

import shutil
import subprocess
import sys

import pytest
from conftest import REPO

from harness.api.registry import SUITES, load_plugins

load_plugins()
LIMITS = {"libero-real-spatial": 220, "libero-real-object": 280, "libero-real-goal": 300, "libero-real-10": 520}


def run_script(script: str, tmp_path, *args: str, prefix: tuple[str, ...] = (), timeout: int = 900):
    """Run a check script in a fresh interpreter (LIBERO's imports and GL state stay out of pytest's)."""
    return subprocess.run(
        [*prefix, sys.executable, "-c", script, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**__import__("os").environ, "HARNESS_HOME": str(tmp_path)},
        timeout=timeout,
    )


def test_suites_hold_liberos_tasks_language_and_episode_limits():
    for name, limit in LIMITS.items():
        tasks = SUITES.get(name).cls().tasks()
        assert len(tasks) == 10 and all(t.max_episode_steps == limit for t in tasks), name
    spatial = SUITES.get("libero-real-spatial").cls().tasks()
    assert (
        spatial[0].instruction == "pick up the black bowl between the plate and the ramekin and place it on the plate"
    )
    ten = SUITES.get("libero-real-10").cls().tasks()  # LIBERO-10 names carry a scene prefix the language drops
    assert ten[0].id.startswith("LIVING_ROOM_SCENE") and not ten[0].instruction.lower().startswith("living")
    assert SUITES.get("libero-real-spatial").cls().variants() == ("unseen-task", "lighting", "camera")


def test_source_tasks_are_libero_90_pick_and_place_tasks_disjoint_from_the_targets():
    import re

    from suites import libero_compat

    libero_90 = set(libero_compat.task_map()["libero_90"])
    targets = {t.id for name in LIMITS for t in SUITES.get(name).cls().tasks()}
    for name in LIMITS:
        sources = SUITES.get(name).cls().source_tasks()
        assert sources, name
        for task in sources:
            assert task.id in libero_90 and task.id not in targets, task.id
            bddl = libero_compat.bddl_file("libero_90", task.id).read_text()
            atoms = re.findall(r"\((\w+) \w+(?: \w+)?\)", bddl[bddl.index("(:goal") :])
            assert atoms in (["On"], ["In"]), (task.id, atoms)  # one placement: the expert's skill
            assert not task.instruction.lower().startswith(("kitchen", "living")), task.instruction


def test_official_initial_states_are_fifty_per_task():
    from suites import libero_compat

    for name in LIMITS:
        for task in SUITES.get(name).cls().tasks():
            states = libero_compat.init_states(task.params["folder"], task.params["name"])
            assert states.ndim == 2 and len(states) == 50, task.id


ENV_CHECK = r"""
import numpy as np
from harness.api.registry import SUITES, load_plugins
from suites.libero_real import LiberoRealConfig
from suites import libero_compat
load_plugins()
for name in ("libero-real-spatial", "libero-real-object"):  # a table scene and a floor scene
    suite = SUITES.get(name).cls(LiberoRealConfig(settle_steps=0))
    task = suite.tasks()[1]
    env = suite.make_env(task, 32)
    official = libero_compat.init_states(task.params["folder"], task.params["name"])
    obs, info = env.reset(options={"init_index": 3, "split": "eval"})
    sim_state = env.unwrapped.env.get_sim_state()
    assert np.allclose(sim_state, official[3]), "not the official initial state"
    assert set(obs["images"]) == {"agentview", "robot0_eye_in_hand"} and obs["state"].shape == (8,)
    assert all(im.shape == (32, 32, 3) and im.std() > 5 for im in obs["images"].values()), "blank render"
    assert info["is_success"] is False
    obs, r, term, trunc, info = env.step(np.zeros(7, np.float32))
    assert obs["state"].shape == (8,) and not term
    demo, _ = env.reset(options={"init_index": 3, "split": "demo"})
    placed = env.unwrapped.env.get_sim_state()
    assert min(np.abs(placed - s).max() for s in official) > 1e-3, "a demo state equals an official one"
    sim = env.unwrapped.sim_env.sim  # a fresh placement keeps the model: the twin still drawn
    drawn = sim._render_context_offscreen.model._model
    assert drawn.mesh_facenum.sum() < sim.model._model.mesh_facenum.sum(), "pictures of the full meshes"
    env.close()
from harness.api.errors import HarnessError
long = SUITES.get("libero-real-10").cls(LiberoRealConfig(settle_steps=0))
# Closing is a goal the expert does not do (it opens drawers, turns knobs and places): refused
# with a clear error before it moves, not run into a demo that cannot succeed.
task = next(t for t in long.tasks() if "microwave and close it" in t.instruction)
env = long.make_env(task, 32)
env.reset(options={"init_index": 0, "split": "eval"})
try:
    long.expert(task).reset(env)
    raise AssertionError("the expert took a goal it cannot do")
except HarnessError as err:
    assert "'close'" in str(err) and "data.tasks" in str(err), err
env.close()
print("ok")
"""


@pytest.mark.slow
def test_envs_reset_to_official_states_render_and_step_without_network(tmp_path):
    # Under a network namespace with no interfaces when the machine allows one: a download path
    # taken anywhere (assets, configs, models) fails the test instead of passing quietly.
    prefix = (
        ["unshare", "-rn"]
        if shutil.which("unshare") and subprocess.run(["unshare", "-rn", "true"]).returncode == 0
        else []
    )
    out = run_script(ENV_CHECK, tmp_path, prefix=tuple(prefix), timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


GOAL_CHECK = r"""
import sys
from harness.api.registry import SUITES, load_plugins
from suites.libero_real import LiberoRealConfig
from suites.libero_real_sim import teleport_to_goal
load_plugins()
# Physical placements first (the object falls onto its target and rests there), in the order that
# settles LIBERO's scenes soonest; a placement without physics last (a region's check needs no contact).
TRIES = [("", 0.01, 25), ("", 0.04, 25), ("x", 0.01, 25), ("zy", 0.01, 25), ("", 0.01, 0)]
for name in sys.argv[1:]:
    suite = SUITES.get(name).cls(LiberoRealConfig(settle_steps=0, pictures=False))  # predicates only: no renderer
    for task in suite.tasks():
        env = suite.make_env(task, 32)
        _, info = env.reset(options={"init_index": 0, "split": "eval"})
        start = env.unwrapped.env.get_sim_state()
        passed = None
        for turn, drop, steps in TRIES:
            env.unwrapped.env.set_init_state(start)
            if teleport_to_goal(env, drop, settle_steps=steps, turn=turn):
                passed = (turn or "as-is") + (" resting" if steps else " placed")
                break
        env.close()
        print(name, task.id, "initial", info["is_success"], "goal", passed, flush=True)
"""


@pytest.mark.slow
@pytest.mark.parametrize("name", list(LIMITS))
def test_every_task_is_not_done_at_its_official_start_and_done_at_a_teleported_goal(tmp_path, name):
    # Every task of the suite: the success predicate is False at an official initial state and True
    # once the goal's objects and joints are put in place by hand (the predicates are wired). One suite
    # per test: building ten scenes is single-threaded work, and a parallel run spreads the four.
    out = run_script(GOAL_CHECK, tmp_path, name, timeout=1800)
    rows = [line.split() for line in out.stdout.splitlines() if line.startswith("libero-real-")]
    assert len(rows) == 10, out.stderr[-3000:]
    bad = [" ".join(r) for r in rows if r[3] != "False" or r[5] == "None"]
    assert not bad, "\n".join(bad)


PLACEMENT_CHECK = r"""
import numpy as np
from harness.api.registry import SUITES, load_plugins
from suites.libero_real import LiberoRealConfig
load_plugins()
suite = SUITES.get("libero-real-spatial").cls(LiberoRealConfig(settle_steps=0, pictures=False))
tasks = suite.tasks()
# Bowls that start on a fixture's site: in the cabinet's top drawer, on the stove
for i in (4, 7):
    env = suite.make_env(tasks[i], 32)
    for seed in (5, 6):  # the second after an episode has moved the fixtures
        _, info = env.reset(seed=seed, options={"split": "demo"})
        s = info["init_seed"]
        soft = env.unwrapped.env.get_sim_state().copy()
        soft_fixtures = env.unwrapped.sim_env.sim.model.body_pos.copy()
        for _ in range(5):
            env.step(np.random.uniform(-1, 1, 7).astype(np.float32))
        lib = env.unwrapped.sim_env
        lib.hard_reset = True  # LIBERO's own way: the model compiled anew
        # LIBERO appends its joint samplers (a drawer's opening) at every model build, so a second
        # build draws each twice: compare with the sampler set of an env's first build
        lib.object_property_initializers = []
        saved = np.random.get_state()
        np.random.seed(s % 2**32)
        env.unwrapped.env.seed(s)
        env.unwrapped.env.reset()
        np.random.set_state(saved)
        lib.hard_reset = False
        hard = env.unwrapped.env.get_sim_state()
        assert np.abs(soft - hard).max() < 1e-9, (i, seed, np.abs(soft - hard).max())
        assert np.abs(soft_fixtures - lib.sim.model.body_pos).max() < 1e-9, (i, seed)
    env.close()
print("ok")
"""


@pytest.mark.slow
def test_a_fresh_placement_without_rebuilding_the_model_is_liberos_own(tmp_path):
    # The harness draws demo and validation placements with a soft reset (seconds cheaper); with the
    # fixtures put back first, it must give exactly the state LIBERO's hard reset gives for the seed.
    out = run_script(PLACEMENT_CHECK, tmp_path)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


VARIANT_CHECK = r"""
import numpy as np
from harness.api.registry import SUITES, load_plugins
from suites.libero_real import LiberoRealConfig
load_plugins()
suite = SUITES.get("libero-real-spatial").cls(LiberoRealConfig(settle_steps=0))
task = suite.tasks()[0]
def first(variant, index=3):
    env = suite.make_env(task, 32, variant)
    shots = []
    for _ in range(2):  # the same episode twice: the same perturbation
        obs, _ = env.reset(options={"init_index": index, "split": "eval"})
        shots.append((np.concatenate([obs["images"][c] for c in sorted(obs["images"])], 1).astype(float),
                      env.unwrapped.env.get_sim_state().copy()))
    env.close()
    assert np.array_equal(shots[0][0], shots[1][0]), (variant, "not reproducible")
    return shots[0]
plain, state = first(None)
for variant in ("lighting", "camera"):
    img, s = first(variant)
    assert np.array_equal(s, state), (variant, "the perturbation changed the physics")
    diff = np.abs(img - plain).mean()
    assert diff > 2.0, (variant, diff)  # the pictures change (pixel values of 255)
    print(variant, round(diff, 2))
print("ok")
"""


@pytest.mark.slow
def test_lighting_and_camera_variants_perturb_the_pictures_not_the_physics(tmp_path):
    out = run_script(VARIANT_CHECK, tmp_path)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


GOAL_EXPERT_CHECK = r"""
from harness.api.registry import SUITES, load_plugins
from harness.data import demos
from suites.libero_real import LiberoRealConfig
load_plugins()
suite = SUITES.get("libero-real-goal").cls(LiberoRealConfig(cameras=("agentview",)))
tasks = suite.tasks()
for i in (1, 5, 7):  # the bowl on the stove's cook region, push the plate, turn on the stove
    kept, tries = demos._task_demos(suite, tasks[i], 1, 32, stop_at_tries=1)
    print(tasks[i].id, len(kept), tries, flush=True)
    assert len(kept) == 1, tasks[i].id
# open the middle drawer: 4/10 fresh placements (a bowl in front of the cabinet can stop the hand)
kept, tries = demos._task_demos(suite, tasks[0], 1, 32, stop_at_tries=3)
print(tasks[0].id, len(kept), tries, flush=True)
assert len(kept) == 1, tasks[0].id
print("ok")
"""


@pytest.mark.slow
def test_the_expert_places_on_a_region_pushes_a_plate_turns_a_knob_and_opens_a_drawer(tmp_path):
    # LIBERO's own success check decides: the v4 and v5 skills beyond pick-and-place.
    out = run_script(GOAL_EXPERT_CHECK, tmp_path)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stdout + out.stderr[-3000:]


def test_a_missing_libero_install_is_one_line(monkeypatch):
    from harness.api.errors import HarnessError
    from suites import libero_compat

    libero_compat.paths.cache_clear()
    monkeypatch.setattr(libero_compat.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(HarnessError, match="scripts/setup.sh"):
        libero_compat.paths()
    libero_compat.paths.cache_clear()


def test_liberos_language_rule():
    from suites.libero_compat import language

    assert (
        language("KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it")
        == "turn on the stove and put the moka pot on it"
    )
    assert language("open_the_middle_drawer_of_the_cabinet") == "open the middle drawer of the cabinet"


def test_a_run_without_pictures_is_refused_in_one_line():
    from harness.api.errors import UsageError
    from suites.libero_real import LiberoRealConfig

    with pytest.raises(UsageError, match="suite.pictures"):
        LiberoRealConfig(pictures=False).validate()
