import numpy as np
import pytest
from conftest import expert_episode

from harness.api.registry import SUITES, load_plugins
from harness.api.suite import init_seed

pytestmark = pytest.mark.slow  # simulators, whole cells or sweeps: `pytest -m "not slow"` skips them

load_plugins()
DMC = ["dmc-reacher", "dmc-reacher-hard", "dmc-point-mass", "dmc-cartpole"]
LIBERO = ["libero-spatial", "libero-object", "libero-goal", "libero-long"]
SIMPLER = ["simpler-pick", "simpler-move", "simpler-drawer"]
ALL = DMC + LIBERO + SIMPLER
SIZE = 32
_ENVS: dict = {}


@pytest.fixture(params=ALL)
def suite(request):
    return SUITES.get(request.param).cls()


def _env(suite, task):
    """One env per (suite, cameras, task) for the whole module: robosuite and SAPIEN envs take seconds to build."""
    key = (suite.name, suite.obs_spec(SIZE).cameras, task.id)
    if key not in _ENVS:
        _ENVS[key] = suite.make_env(task, SIZE)
    return _ENVS[key]


@pytest.fixture(scope="module", autouse=True)
def _close_envs():
    yield
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def _expert_runs(suite):
    """(task, seeds) to roll: every task x 2 for the cheap dm-control suites; for a robosuite or
    SAPIEN suite one seed of its first task and one of its last (a rendered Panda step costs ~30 ms)."""
    tasks = suite.tasks()
    if suite.name in DMC:
        return [(t, range(2)) for t in tasks]
    return [(tasks[0], range(1)), (tasks[-1], range(1))]


def test_tasks_have_instructions_and_limits(suite):
    tasks = suite.tasks()
    assert len(tasks) >= 4
    assert len({t.id for t in tasks}) == len(tasks)
    assert len({t.instruction for t in tasks}) == len(tasks)
    assert all(t.max_episode_steps > 0 for t in tasks)


def test_source_tasks_are_disjoint_from_targets(suite):
    targets, sources = suite.tasks(), suite.source_tasks()
    assert len(sources) >= 4
    assert not {t.id for t in targets} & {t.id for t in sources}
    assert not {t.instruction for t in targets} & {t.instruction for t in sources}
    obs, info = _env(suite, sources[0]).reset(options={"init_index": 0})
    assert info["instruction"] == sources[0].instruction


def test_env_contract(suite):
    task = suite.tasks()[0]
    env = _env(suite, task)
    obs, info = env.reset(options={"init_index": 3, "split": "eval"})
    assert env.observation_space.contains(obs)
    assert tuple(obs["images"]) == suite.obs_spec(SIZE).cameras
    for img in obs["images"].values():
        assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8 and img.std() > 1  # a real picture
    assert obs["state"].shape == (suite.obs_spec(SIZE).state_dim,)
    assert env.unwrapped.instruction == task.instruction == info["instruction"]
    spec = suite.action_spec()
    assert env.action_space.shape == (spec.dim,)
    _, _, term, trunc, info = env.step(np.zeros(spec.dim))
    assert isinstance(info["is_success"], bool)


def test_initial_states_reproducible_from_index_and_splits_disjoint(suite):
    task = suite.tasks()[0]
    env = _env(suite, task)
    a, _ = env.reset(options={"init_index": 7, "split": "eval"})
    env.reset(options={"init_index": 2, "split": "eval"})
    b, _ = env.reset(options={"init_index": 7, "split": "eval"})
    c, _ = env.reset(options={"init_index": 7, "split": "demo"})
    cam = suite.obs_spec(SIZE).cameras[0]
    np.testing.assert_array_equal(a["images"][cam], b["images"][cam])
    np.testing.assert_array_equal(a["state"], b["state"])
    # Some suites observe only proprio (objects move, the arm starts alike): the picture must differ.
    assert not (np.array_equal(a["state"], c["state"]) and np.array_equal(a["images"][cam], c["images"][cam]))
    eval_seeds = {init_seed(suite.name, task.id, "eval", i) for i in range(suite.num_eval_states)}
    demo_seeds = {init_seed(suite.name, task.id, "demo", i) for i in range(200)}
    val_seeds = {init_seed(suite.name, task.id, "val", i) for i in range(suite.num_eval_states)}
    assert len(eval_seeds) == suite.num_eval_states and not eval_seeds & demo_seeds
    assert len(val_seeds) == suite.num_eval_states and not val_seeds & (eval_seeds | demo_seeds)


def _without_pictures(suite):
    """The same suite with envs that render nothing, where its config offers it (``suite.pictures``):
    the expert and the success check read the state; a rendered step is most of a step's cost."""
    import dataclasses

    if "pictures" not in {f.name for f in dataclasses.fields(suite.cfg)}:
        return suite, _env
    plain = type(suite)(dataclasses.replace(suite.cfg, pictures=False))
    return plain, lambda s, task: s.make_env(task, SIZE)


def test_expert_succeeds_and_zero_policy_does_not(suite):
    """The expert solves >= 90% of episodes; doing nothing solves almost none (the task is real)."""
    expert_ok = zero_ok = n = 0
    suite, make = _without_pictures(suite)
    zero = np.zeros(suite.action_spec().dim)
    for task, seeds in _expert_runs(suite):
        env = make(suite, task)
        for i in seeds:
            expert_ok += expert_episode(suite, env, task, i)["is_success"]
            env.reset(options={"init_index": i, "split": "demo"})
            for _ in range(20):  # only shows the initial state is not already a success
                _, _, term, trunc, info = env.step(zero)
                if term or trunc:
                    break
            zero_ok += info["is_success"]
            n += 1
        if make is not _env:
            env.close()
    assert expert_ok / n >= 0.9
    assert zero_ok / n <= 0.1


def test_reacher_instruction_matches_target_direction():
    suite = SUITES.get("dmc-reacher").cls()
    for task in suite.tasks():
        env = suite.make_env(task, 16)
        env.reset(options={"init_index": 0})
        x, y = env.unwrapped.physics.named.model.geom_pos["target", ["x", "y"]]
        env.close()
        assert ("upper" in task.instruction) == (y > 0)
        assert ("left" in task.instruction) == (x < 0)
        r = np.hypot(x, y)
        assert (r > 0.14) == ("far" in task.instruction)


def test_rewired_targets_keep_source_tasks_on_the_pretraining_robot():
    from harness.api.suite import ActionMap

    for name in ("dmc-reacher", "dmc-point-mass", "dmc-cartpole"):
        entry = SUITES.get(name)
        suite = entry.cls()
        target, source = suite.tasks()[0], suite.source_tasks()[0]
        assert suite.action_map(target) == suite.rewiring and not suite.rewiring.is_identity
        assert suite.action_map(source).is_identity
        assert entry.cls(entry.config_cls(embodiment="source")).action_map(target).is_identity
        a = np.arange(1.0, suite.action_spec().dim + 1)
        np.testing.assert_array_equal(suite.rewiring.to_policy(suite.rewiring.to_robot(a)), a)
    # On the rewired reacher the first action dimension turns the wrist, on the source robot the shoulder.
    suite = SUITES.get("dmc-reacher").cls()
    moved = {}
    for task in (suite.tasks()[0], suite.source_tasks()[0]):
        env = suite.make_env(task, 16)
        env.reset(options={"init_index": 0})
        q0 = env.unwrapped.physics.data.qpos[:2].copy()
        for _ in range(5):
            env.step(np.array([1.0, 0.0]))
        moved[task.id in {t.id for t in suite.source_tasks()}] = np.abs(env.unwrapped.physics.data.qpos[:2] - q0)
        env.close()
    assert moved[True][0] > moved[True][1] and moved[False][1] > moved[False][0]
    assert ActionMap.identity(2).is_identity


def test_libero_proprio_velocity_is_the_end_effector_motion_of_the_last_step():
    from suites.libero import LiberoConfig, LiberoSpatial

    suite = LiberoSpatial(LiberoConfig(proprio_velocity=True))
    assert suite.obs_spec(32).state_dim == 11
    env = suite.make_env(suite.tasks()[0], 32)
    try:
        obs, _ = env.reset(options={"init_index": 0})
        assert obs["state"].shape == (11,) and np.all(obs["state"][8:] == 0)  # at rest after a reset
        before = obs["state"][:3].copy()
        for _ in range(3):
            obs, *_ = env.step(np.array([0, 0, 1, 0, 0, 0, -1], np.float32))  # straight up
        moved = obs["state"][:3] - before
        assert moved[2] > 0 and obs["state"][10] > 0  # rising, and the velocity says so
        again, _ = env.reset(options={"init_index": 0})
        assert np.all(again["state"][8:] == 0)  # no motion carried over from the last episode
    finally:
        env.close()


def test_libero_expert_still_succeeds_with_velocity_in_the_state():
    # The expert reads the finger joints from the state: appending velocity must not move them.
    from harness.data.demos import _rollout
    from suites.libero import LiberoConfig, LiberoSpatial

    suite = LiberoSpatial(LiberoConfig(proprio_velocity=True, object_yaw=0.0))
    task = suite.tasks()[0]
    env = suite.make_env(task, 32)
    try:
        _, success = _rollout(suite, env, task, 0)
    finally:
        env.close()
    assert success


def test_libero_funnel_expert_succeeds_in_fewer_steps_than_the_waypoint_expert():
    # Diagonal approaches (down while sideways) against stop-above-then-down: both succeed on a
    # stack (the tightest release), the funnel sooner.
    from harness.data.demos import _rollout
    from suites.libero import LiberoConfig, LiberoGoal

    lengths = {}
    for approach in ("funnel", "waypoints"):
        suite = LiberoGoal(LiberoConfig(expert=approach, object_yaw=0.0, cameras=("agentview",)))
        task = suite.task("stack-red-on-green")
        env = suite.make_env(task, 32)
        try:
            traj, success = _rollout(suite, env, task, 0)
        finally:
            env.close()
        assert success, approach
        lengths[approach] = len(traj["actions"])
    assert lengths["funnel"] < lengths["waypoints"]


def test_funnel_target_rises_with_the_horizontal_distance_up_to_its_height():
    from suites.robosuite_sim import TabletopExpert

    e = TabletopExpert("funnel")
    point = np.array([0.1, 0.0, 0.85])
    above = e._funnel(np.array([0.1, 0.0, 1.0]), point, 0.12)
    np.testing.assert_allclose(above, point)  # right above: straight down to the point
    near = e._funnel(np.array([0.1, 0.02, 1.0]), point, 0.12)
    np.testing.assert_allclose(near, point + [0, 0, e.funnel_slope * 0.02])
    far = e._funnel(np.array([0.4, 0.0, 1.0]), point, 0.12)
    np.testing.assert_allclose(far, point + [0, 0, 0.12])  # capped at the carry height
    with pytest.raises(ValueError, match="valid: funnel, waypoints"):
        TabletopExpert("teleport")


@pytest.mark.parametrize("name", DMC)
def test_a_switched_env_plays_as_a_fresh_one_and_evaluation_builds_one_per_slot(name, monkeypatch):
    from harness.evaluation.vector import EnvGroup

    s = SUITES.get(name).cls()
    a, b = s.tasks()[0], s.tasks()[-1]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (5, s.action_spec().dim)).astype(np.float32)

    def play(env):
        obs, _ = env.reset(options={"init_index": 2, "split": "eval"})
        seen = [obs]
        for act in actions:
            seen.append(env.step(act)[0])
        return seen

    fresh, switched = s.make_env(b, SIZE), s.make_env(a, SIZE)
    play(switched)  # an episode of another task first: nothing of it may carry over
    assert switched.unwrapped.switch_task(b)
    for x, y in zip(play(fresh), play(switched), strict=True):
        assert np.array_equal(x["state"], y["state"])
        assert all(np.array_equal(x["images"][c], y["images"][c]) for c in x["images"])
    assert switched.unwrapped.instruction == b.instruction
    fresh.close(), switched.close()

    built = []
    make = s.make_env
    monkeypatch.setattr(s, "make_env", lambda *a, **k: built.append(1) or make(*a, **k))
    group = EnvGroup(s, SIZE, 1)
    for task in s.tasks():
        group.next_episodes = [(task.id, 0, "eval")]
        group.reset()
    assert len(built) == 1  # one simulator for every task
    group.close()


@pytest.mark.parametrize("name", ["dmc-reacher", "libero-spatial"])
def test_envs_without_pictures_step_the_same_states_and_a_run_refuses_them(name):
    import dataclasses

    from harness.api.errors import UsageError

    s = SUITES.get(name).cls()
    plain = type(s)(dataclasses.replace(s.cfg, pictures=False))
    task = s.tasks()[0]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (5, s.action_spec().dim)).astype(np.float32)
    a, b = s.make_env(task, SIZE), plain.make_env(task, SIZE)
    try:
        for env in (a, b):
            env.reset(options={"init_index": 1, "split": "eval"})
        for act in actions:
            x, y = a.step(act)[0], b.step(act)[0]
            assert np.array_equal(x["state"], y["state"]) and y["images"] == {} and x["images"]
    finally:
        a.close(), b.close()
    with pytest.raises(UsageError, match="suite.pictures"):
        plain.cfg.validate()
