"""The LIBERO-style goal checks: placed and chained goals on top of robosuite's contact and grasp checks."""

import numpy as np
import pytest

from harness.api.registry import SUITES, load_plugins

load_plugins()


def _put(rs, name, xyz):
    obj = rs.objects[name]
    rs.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([xyz, [1.0, 0.0, 0.0, 0.0]]))
    rs.sim.data.set_joint_qvel(obj.joints[0], np.zeros(6))
    rs.sim.forward()


def _settle(env, steps=15):
    for _ in range(steps):
        env.step(np.array([0, 0, 0.3, 0, 0, 0, -1.0]))  # hand moves up, gripper open: nothing is held


def _on_top_of(rs, a, b):
    """Where ``a`` rests on ``b``: centred over it, bottom touching b's top."""
    pb = rs.pos(b)
    z = pb[2] + float(rs.objects[b].top_offset[2]) - float(rs.objects[a].bottom_offset[2]) + 0.002
    return np.array([pb[0], pb[1], z])


@pytest.fixture(scope="module")
def long_env():
    suite = SUITES.get("libero-long").cls(SUITES.get("libero-long").config_cls(cameras=("agentview",)))
    task = suite.task("red-plate-green-on-red")  # goals: red on plate, then green on red
    env = suite.make_env(task, 16)
    yield env
    env.close()


def test_chained_goal_needs_both_subgoals(long_env):
    env = long_env
    env.reset(options={"init_index": 0})
    rs = env.unwrapped.rs
    _put(rs, "red_cube", _on_top_of(rs, "red_cube", "plate"))
    _settle(env)
    assert rs.goal_holds(("on", "red_cube", "plate"))
    assert not rs.goal_holds(("on", "green_cube", "red_cube"))
    assert not env.unwrapped.is_success()  # one sub-goal of two is not success
    _put(rs, "green_cube", _on_top_of(rs, "green_cube", "red_cube"))
    _settle(env)
    assert rs.goal_holds(("on", "green_cube", "red_cube"))
    assert env.unwrapped.is_success()


def test_on_needs_contact_not_just_position(long_env):
    env = long_env
    env.reset(options={"init_index": 1})
    rs = env.unwrapped.rs
    hover = _on_top_of(rs, "red_cube", "plate") + np.array([0, 0, 0.1])
    _put(rs, "red_cube", hover)  # above the plate, in the air: not on it
    assert not rs.goal_holds(("on", "red_cube", "plate"))
    off = rs.pos("plate") + np.array([0.0, 0.2, 0.0])
    off[2] = rs.resting_z("red_cube")
    _put(rs, "red_cube", off)  # on the table beside the plate
    _settle(env)
    assert not rs.goal_holds(("on", "red_cube", "plate"))


def test_spatial_success_needs_the_named_cube():
    entry = SUITES.get("libero-spatial")
    suite = entry.cls(entry.config_cls(cameras=("agentview",)))
    env = suite.make_env(suite.task("left"), 16)
    try:
        env.reset(options={"init_index": 0})
        rs = env.unwrapped.rs
        assert rs.pos("cube_a")[1] < rs.pos("cube_b")[1]  # "left" in the agent view is -y
        _put(rs, "cube_b", _on_top_of(rs, "cube_b", "plate"))  # the other, identical cube
        _settle(env)
        assert rs.goal_holds(("on", "cube_b", "plate")) and not env.unwrapped.is_success()
        _put(rs, "cube_b", np.array([0.0, 0.3, rs.resting_z("cube_b")]))
        _put(rs, "cube_a", _on_top_of(rs, "cube_a", "plate"))
        _settle(env)
        assert env.unwrapped.is_success()
    finally:
        env.close()


def test_object_layout_shuffles_with_the_initial_state():
    entry = SUITES.get("libero-object")
    suite = entry.cls(entry.config_cls(cameras=("agentview",)))
    env = suite.make_env(suite.tasks()[0], 16)
    try:
        where = []
        for i in range(4):
            env.reset(options={"init_index": i})
            rs = env.unwrapped.rs
            where.append(tuple(tuple(np.round(rs.pos(n)[:2], 1)) for n in ("can", "milk", "bread")))
    finally:
        env.close()
    assert len(set(where)) > 1


def test_object_yaw_bounds_the_initial_yaw():
    entry = SUITES.get("libero-spatial")
    env = entry.cls(entry.config_cls(cameras=("agentview",), object_yaw=0.0)).make_env(entry.cls().tasks()[0], 16)
    try:
        env.reset(options={"init_index": 3})
        assert abs(env.unwrapped.rs.yaw("cube_a")) < 1e-3
    finally:
        env.close()


def test_envs_sharing_a_process_render_their_own_scene():
    """robosuite renders into the current GL context; each env must make its own current first
    (here a dm-control env renders in between, as in a test session or a mixed eval group)."""
    suite = SUITES.get("libero-goal").cls()
    other = SUITES.get("dmc-reacher").cls()
    a = suite.make_env(suite.tasks()[0], 24)
    b = other.make_env(other.tasks()[0], 24)
    try:
        first, _ = a.reset(options={"init_index": 0})
        b.reset(options={"init_index": 5})
        b.step(np.zeros(2))
        again, _ = a.reset(options={"init_index": 0})
    finally:
        a.close()
        b.close()
    for cam in first["images"]:
        np.testing.assert_array_equal(first["images"][cam], again["images"][cam])


def test_closing_one_env_leaves_the_others_rendering_their_own_scene():
    # An eval group rebuilds a slot's env for the next task while its other envs live on: closing
    # an env freed the GL buffers of whichever env's context was current (stale frames from then on).
    suite = SUITES.get("libero-spatial").cls(SUITES.get("libero-spatial").config_cls(cameras=("agentview",)))
    task = suite.task("front")
    ref_env = suite.make_env(task, 24)
    try:
        ref = [ref_env.reset(options={"init_index": 0})[0]["images"]["agentview"]]
        ref += [ref_env.step(np.array([0.3, 0, -0.3, 0, 0, 0, -1.0]))[0]["images"]["agentview"] for _ in range(3)]
    finally:
        ref_env.close()
    old = suite.make_env(suite.task("left"), 24)
    old.reset(options={"init_index": 0})
    env = suite.make_env(task, 24)
    try:
        old.close()  # after the new env exists, its context current
        got = [env.reset(options={"init_index": 0})[0]["images"]["agentview"]]
        got += [env.step(np.array([0.3, 0, -0.3, 0, 0, 0, -1.0]))[0]["images"]["agentview"] for _ in range(3)]
    finally:
        env.close()
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)


def test_libero_long_counts_its_subgoals_in_order(long_env):
    env = long_env
    env.reset(options={"init_index": 2})
    rs = env.unwrapped.rs
    assert env.unwrapped.completed == 0
    _put(rs, "red_cube", _on_top_of(rs, "red_cube", "plate"))
    _settle(env)
    assert env.unwrapped.completed == 1 and not env.unwrapped.is_success()
    _put(rs, "green_cube", _on_top_of(rs, "green_cube", "red_cube"))
    _settle(env)
    assert env.unwrapped.completed == 2 and env.unwrapped.is_success()


def test_calvin_chain_gives_the_next_instruction_only_after_the_current_subtask_and_stops_when_one_runs_out():
    from dataclasses import replace

    suite = SUITES.get("calvin-style").cls(SUITES.get("calvin-style").config_cls(cameras=("agentview",)))
    chain_task = suite.tasks()[1]  # red on the yellow plate, then red on the pink plate, ...
    first, second = chain_task.params["chain"][:2]
    assert first["goal"] == ("on", "red_cube", "yellow_plate") and second["goal"] == ("on", "red_cube", "pink_plate")
    task = replace(chain_task, params={**chain_task.params, "subtask_steps": 20})
    env = suite.make_env(task, 16)
    try:
        _, info = env.reset(options={"init_index": 0})
        assert info["completed"] == 0 and env.unwrapped.instruction == first["instruction"]
        assert task.instruction_at(0) == first["instruction"] and task.instruction_at(9) == task.subtasks[-1]
        rs = env.unwrapped.rs
        _put(rs, "green_cube", _on_top_of(rs, "green_cube", "pink_plate"))  # another sub-task's goal: no progress
        _settle(env, 3)
        assert env.unwrapped.completed == 0
        _put(rs, "red_cube", _on_top_of(rs, "red_cube", "yellow_plate"))
        _, _, _, _, info = env.step(np.array([0, 0, 0.3, 0, 0, 0, -1.0]))
        for _ in range(10):  # the cube settles on the plate
            if info["completed"]:
                break
            _, _, _, _, info = env.step(np.array([0, 0, 0.3, 0, 0, 0, -1.0]))
        assert info["completed"] == 1 and info["instruction"] == second["instruction"]
        truncated = False
        for step in range(25):  # noqa: B007 - read after the loop: nothing moves the red cube, the sub-task runs out of its 20 steps
            _, _, terminated, truncated, info = env.step(np.zeros(7))
            if truncated:
                break
        assert truncated and not terminated and step + 1 == 20 and info["completed"] == 1
    finally:
        env.close()


def test_calvin_chains_are_feasible_and_demonstrations_cut_per_subtask():
    from suites.calvin import CHAIN_LENGTH, feasible, sample_chains

    support = {"red_cube": "table", "green_cube": "red_cube", "blue_cube": "table"}  # green stands on red
    assert not feasible(support, ("on", "red_cube", "yellow_plate"))  # red is under green
    assert not feasible(support, ("on", "blue_cube", "red_cube"))  # red is taken
    assert not feasible(support, ("on", "green_cube", "red_cube"))  # already there
    assert feasible(support, ("on", "green_cube", "blue_cube"))
    for chain in sample_chains(6):
        state = {c: "table" for c in ("red_cube", "green_cube", "blue_cube")}
        assert len(chain) == CHAIN_LENGTH
        for sub in chain:
            assert feasible(state, sub["goal"])
            state[sub["goal"][1]] = sub["goal"][2]
    suite = SUITES.get("calvin-style").cls()
    task = suite.tasks()[0]
    done = np.array([0, 0, 0, 1, 1, 2, 3, 3, 4, 4])
    traj = {
        "images": {"agentview": np.arange(10)[:, None]},
        "state": np.arange(10),
        "actions": np.arange(10),
        "completed": done,
    }
    parts = suite.segments(task, traj)
    assert [p[0] for p in parts] == list(task.subtasks)
    assert [list(p[1]["actions"]) for p in parts] == [[0, 1, 2], [3, 4], [5], [6, 7], [8, 9]]
    assert list(parts[1][1]["images"]["agentview"][:, 0]) == [3, 4]
    assert suite.segments(suite.source_tasks()[0], traj) == [(suite.source_tasks()[0].instruction, traj)]


def test_average_length_counts_the_subtasks_before_the_first_failure():
    from harness.evaluation.closed_loop import EpisodeRecord
    from harness.experiments.cell import success_metrics

    records = [
        EpisodeRecord("chain-0", 0, 0, 400, False, completed=2),  # failed at sub-task 3: counts 2
        EpisodeRecord("chain-0", 1, 1, 600, True, completed=5),
        EpisodeRecord("chain-1", 0, 2, 100, False, completed=0),
        EpisodeRecord("chain-1", 1, 3, 300, False, completed=1),
    ]
    m = success_metrics(records, chain_length=5)
    assert abs(m["avg_len"] - ((2 + 5) / 2 + (0 + 1) / 2) / 2) < 1e-9  # mean over chains of the tasks
    assert m["avg_len_ci_low"] <= m["avg_len"] <= m["avg_len_ci_high"]
    assert m["chain_success/1"] == (1.0 + 0.5) / 2 and m["chain_success/3"] == (0.5 + 0.0) / 2
    assert m["chain_success/5"] == 0.25 and m["completed/chain-0/2"] == 1.0 and m["completed/chain-1/0"] == 1.0
    assert "avg_len" not in success_metrics(records)


def test_coarse_meshes_change_the_pictures_only():
    """calvin-style draws its pictures with the render twin (suites.render_lod) and no anti-aliasing:
    the same actions give the same states as with full meshes, and nearly the same pictures."""
    entry = SUITES.get("calvin-style")
    assert entry.cls.defaults["suite.visual_max_faces"] == 1000 and entry.cls.defaults["suite.antialias"] is False
    suite = entry.cls(entry.config_cls(visual_max_faces=1000, antialias=False))
    plain = entry.cls(entry.config_cls(visual_max_faces=0, antialias=True))
    task = suite.tasks()[0]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 7)).astype(np.float32)
    runs = {}
    for name, s in (("coarse", suite), ("full", plain)):
        env = s.make_env(task, 48)
        try:
            obs, _ = env.reset(options={"init_index": 0})
            frames, states = [obs["images"]], [obs["state"]]
            for a in actions:
                obs, *_ = env.step(a)
                frames.append(obs["images"])
                states.append(obs["state"])
            sim = env.unwrapped.rs.sim
            twin = getattr(sim._render_context_offscreen, "_lod_twin", None)
            runs[name] = (frames, np.array(states), twin, sim.model._model.nmeshface)
        finally:
            env.close()
    (cf, cs, ctwin, faces), (ff, fs, ftwin, _) = runs["coarse"], runs["full"]
    assert ctwin is not None and ftwin is None
    assert ctwin.model._model.nmeshface < faces / 2  # 48.7k of the Panda's and scene's 181.9k
    np.testing.assert_array_equal(cs, fs)  # physics never sees the twin
    for c in cf[0]:
        diff = np.mean([np.abs(a[c].astype(float) - b[c].astype(float)).mean() for a, b in zip(cf, ff)])
        assert 0 < diff < 8.0, (c, diff)


def test_render_settings_hold_without_fast_render():
    """suite.antialias and suite.visual_max_faces are their own settings: with fast_render off they
    still take the buffer's samples to 0 and draw the pictures with the coarse twin."""
    entry = SUITES.get("libero-spatial")
    seen = {}
    for name, cfg in (
        ("default", entry.config_cls(fast_render=False)),
        ("coarse", entry.config_cls(fast_render=False, antialias=False, visual_max_faces=1000)),
    ):
        env = entry.cls(cfg).make_env(entry.cls(cfg).tasks()[0], 32)
        try:
            obs, _ = env.reset(options={"init_index": 0})
            ctx = env.unwrapped.rs.sim._render_context_offscreen
            seen[name] = (ctx.model._model.vis.quality.offsamples, getattr(ctx, "_lod_twin", None), obs["images"])
        finally:
            env.close()
    (d_samples, d_twin, d_img), (c_samples, c_twin, c_img) = seen["default"], seen["coarse"]
    assert d_samples > 0 and d_twin is None
    assert c_samples == 0 and c_twin is not None
    assert any(np.abs(d_img[c].astype(float) - c_img[c].astype(float)).mean() > 0 for c in d_img)


@pytest.mark.parametrize("suite", ["libero-spatial", "libero-real-spatial"])
def test_a_negative_face_budget_is_a_one_line_error(suite):
    from harness.api.errors import UsageError

    with pytest.raises(UsageError, match=r"suite.visual_max_faces -1 must be >= 0 \(0: full meshes\)"):
        SUITES.get(suite).config_cls(visual_max_faces=-1).validate()
