"""The LIBERO-style goal checks: placed and chained goals on top of robosuite's contact and grasp checks."""
import numpy as np
import pytest

from harness.registry import SUITES, load_plugins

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
