import h5py
import numpy as np
import pytest
import torch

from harness.api.errors import UsageError
from harness.api.registry import SUITES, load_plugins
from harness.data import demos
from harness.data.demos import Trajectory
from harness.data.protocol import BatchSampler, LabeledDataset, UnlabeledDataset, split

load_plugins()


def _trajs(n_tasks=3, per_task=10, T=5, A=2):
    rng = np.random.default_rng(0)
    out = []
    for k in range(n_tasks):
        for i in range(per_task):
            out.append(
                Trajectory(
                    f"task{k}",
                    f"do thing {k}",
                    {"fixed": rng.integers(0, 255, (T, 8, 8, 3), np.uint8)},
                    rng.normal(size=(T, 4)).astype(np.float32),
                    rng.normal(size=(T, A)).astype(np.float32),
                    i,
                    1000 + i,
                )
            )
    return out


def test_split_ratio_and_shots_per_task():
    trajs = _trajs()
    s = split(trajs, seed=0, label_ratio=0.2)
    assert len(s.labeled) == 3 * 2 and len(s.unlabeled) == 3 * 8
    s = split(trajs, seed=0, shots=1)
    assert sorted(t.task_id for t in s.labeled) == ["task0", "task1", "task2"]
    assert split(trajs, seed=0, label_ratio=0.01).labeled  # at least one labelled per task
    assert len(split(trajs, seed=0, label_ratio=1.0).unlabeled) == 0


def test_split_depends_on_seed_only():
    trajs = _trajs()
    a = [t.init_index for t in split(trajs, seed=1, label_ratio=0.3).labeled]
    b = [t.init_index for t in split(list(reversed(trajs)), seed=1, label_ratio=0.3).labeled]
    c = [t.init_index for t in split(trajs, seed=2, label_ratio=0.3).labeled]
    assert sorted(a) == sorted(b) and a != c


def test_too_many_shots_is_a_clear_error():
    with pytest.raises(UsageError, match="--shots 11 exceeds the 10 demonstrations"):
        split(_trajs(), seed=0, shots=11)


def _arrays(obj, seen=None):
    """Every array/tensor reachable from an object through containers and instance attributes."""
    seen = seen if seen is not None else set()
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        yield obj
    elif isinstance(obj, torch.Tensor):
        yield obj.numpy()
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _arrays(v, seen)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _arrays(v, seen)
    elif hasattr(obj, "__dict__") and not isinstance(obj, type):
        yield from _arrays(vars(obj), seen)


def test_unlabeled_data_physically_holds_no_actions():
    trajs = _trajs()
    hidden = {(t.task_id, t.init_index): t.actions.copy() for t in trajs}
    s = split(trajs, seed=0, label_ratio=0.2)
    ds = UnlabeledDataset(s.unlabeled, ("do thing 0", "do thing 1", "do thing 2"), ("fixed",))
    batch = BatchSampler(ds, 16, seed=0).next()
    assert "actions" not in batch and not hasattr(ds, "actions")
    assert all(t.actions is None for t in s.unlabeled)
    secret = [hidden[(t.task_id, t.init_index)] for t in s.unlabeled]
    for arr in [*_arrays(ds), *_arrays(batch), *_arrays(s.unlabeled)]:
        if arr.dtype.kind == "f" and arr.ndim >= 1:
            flat = arr.reshape(-1)
            for h in secret:
                # no array contains any hidden action row as a contiguous run of values
                assert not any(np.array_equal(flat[i : i + h.shape[1]], h[0]) for i in range(0, len(flat) - 1))
    # the harness still holds them, for diagnostics
    np.testing.assert_array_equal(s.hidden.lookup(np.array([0]), np.array([1])), secret[0][1:2])
    with pytest.raises(ValueError):
        UnlabeledDataset(s.labeled, ("do thing 0", "do thing 1", "do thing 2"), ("fixed",))


def test_labeled_batch_action_chunks_and_mask():
    trajs = _trajs(n_tasks=1, per_task=1, T=5)
    ds = LabeledDataset(trajs, ("do thing 0",), ("fixed",), action_horizon=3)
    b = ds.batch(np.array([0, 3, 4]))
    assert b["images"].shape == (3, 1, 8, 8, 3) and b["actions"].shape == (3, 3, 2)
    np.testing.assert_array_equal(b["actions"][0].numpy(), trajs[0].actions[0:3])
    assert b["action_mask"].tolist() == [[True, True, True], [True, True, False], [True, False, False]]


def test_observation_window_history_is_the_previous_frames_clamped_at_the_start():
    trajs = _trajs(n_tasks=1, per_task=2, T=5)
    ds = LabeledDataset(trajs, ("do thing 0",), ("fixed",), obs_window=3)
    b = ds.batch(np.array([0, 1, 4, 5, 7]))  # frames 0, 1, 4 of the first trajectory; 0, 2 of the second
    assert b["history"].shape == (5, 2, 1, 8, 8, 3)
    im0, im1 = trajs[0].images["fixed"], trajs[1].images["fixed"]
    expect = [(im0[0], im0[0]), (im0[0], im0[0]), (im0[2], im0[3]), (im1[0], im1[0]), (im1[0], im1[1])]
    expect[1] = (im0[0], im0[0])  # t=1: t-2 clamps to 0, t-1 is 0
    for row, (older, newer) in zip(b["history"].numpy(), expect):
        np.testing.assert_array_equal(row[0, 0], older)
        np.testing.assert_array_equal(row[1, 0], newer)
    assert "history" not in LabeledDataset(trajs, ("do thing 0",), ("fixed",)).batch(np.array([0]))


def test_sampler_state_round_trip():
    ds = LabeledDataset(_trajs(), ("do thing 0", "do thing 1", "do thing 2"), ("fixed",))
    s = BatchSampler(ds, 4, seed=3)
    s.next()
    state = s.state_dict()
    a = s.next()["state"]
    s.load_state_dict(state)
    assert torch.equal(a, s.next()["state"])


def test_demo_cache_layout_and_corrupt_file_regenerated(tmp_path):
    suite = SUITES.get("dmc-reacher").cls()
    tasks = suite.tasks()[:2]
    logs = []
    trajs, rates, path = demos.build_or_load(suite, tasks, 2, 16, tmp_path, log=logs.append)
    assert len(trajs) == 4 and set(rates) == {t.id for t in tasks} and all(0 < r <= 1 for r in rates.values())
    with h5py.File(path) as f:
        g = f["data/demo_0"]
        assert g["obs/image_fixed"].shape[1:] == (16, 16, 3) and g["obs/image_fixed"].dtype == np.uint8
        assert g["actions"].shape == (g.attrs["num_samples"], 2)
        assert g.attrs["success"] and g.attrs["instruction"] == tasks[0].instruction
        assert g.attrs["task_id"] == tasks[0].id and "seed" in g.attrs
    # cached: no regeneration, same content key
    again, _, path2 = demos.build_or_load(suite, tasks, 2, 16, tmp_path, log=logs.append)
    assert path2 == path and "cached" in logs[-1]
    np.testing.assert_array_equal(again[0].actions, trajs[0].actions)
    # a different image size is a different key
    assert demos.cache_key(suite, tasks, 2, 32) != demos.cache_key(suite, tasks, 2, 16)
    # corrupt: truncated file is detected and regenerated
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(demos.CorruptDemoFile):
        demos.load(path)
    regen, _, _ = demos.build_or_load(suite, tasks, 2, 16, tmp_path, log=logs.append)
    assert any("corrupt" in line for line in logs)
    np.testing.assert_array_equal(regen[0].actions, trajs[0].actions)  # the expert is deterministic
    # a writer killed mid-write (no `finally` ran) left its temporaries: the next build under the lock deletes them
    digest = demos.checksum_path(path)
    stale = [path.with_name(f"{path.name}.tmp999999"), digest.with_name(f"{digest.name}.tmp999999")]
    stale[0].write_bytes(b"\0" * 2**21)
    stale[1].write_text("half")
    other = path.with_name("0000000000000000.hdf5.tmp999999")  # another key's writer: not ours to delete
    other.write_bytes(b"x")
    demos.build_or_load(suite, tasks, 2, 16, tmp_path, log=logs.append)
    assert not any(p.exists() for p in stale) and other.exists() and "removed 2 file(s), 2.0 MB" in logs[-2]


def test_random_shift_translates_images_and_resumes_exactly():
    from harness.data.protocol import random_shift

    img = np.zeros((1, 8, 8, 3), np.uint8)
    img[0, 3, 4] = 255
    rng = np.random.default_rng(0)
    out = random_shift(img, 2, rng)
    ys, xs = np.nonzero(out[0, :, :, 0])
    assert out.shape == img.shape and len(ys) >= 1 and abs(ys[0] - 3) <= 2 and abs(xs[0] - 4) <= 2  # moved, not lost
    ds = LabeledDataset(_trajs(), ("do thing 0", "do thing 1", "do thing 2"), ("fixed",))
    plain, shifted = BatchSampler(ds, 16, seed=3), BatchSampler(ds, 16, seed=3, shift=2)
    a, b = plain.next(), shifted.next()
    assert torch.equal(a["state"], b["state"]) and not torch.equal(a["images"], b["images"])  # same frames, moved
    state = shifted.state_dict()
    c = shifted.next()["images"]
    shifted.load_state_dict(state)
    assert torch.equal(c, shifted.next()["images"])


def test_cyclic_arrangements_are_the_rotations_of_the_slots():
    from suites.layout import shuffled_slots

    objs = [{"name": n, "xy": (float(i), 0.0)} for i, n in enumerate("abcde")]
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        slots = shuffled_slots(objs, [list("abcde")], rng, "cyclic")
        order = tuple(int(slots[n][0]) for n in "abcde")
        assert order in {tuple(np.roll(np.arange(5), k)) for k in range(5)}
        seen.add(order)
    assert len(seen) == 5  # every rotation, and only those
    anyperm = {tuple(int(v[0]) for v in shuffled_slots(objs, [list("abcde")], rng).values()) for _ in range(200)}
    assert len(anyperm) > 5
    state = rng.bit_generator.state
    fixed = shuffled_slots(objs, [list("abcde")], rng, "fixed")
    assert [int(fixed[n][0]) for n in "abcde"] == [0, 1, 2, 3, 4]  # every object in its own slot
    assert rng.bit_generator.state == state  # and nothing drawn
    with pytest.raises(ValueError, match="cyclic"):
        shuffled_slots(objs, [list("abcde")], rng, "sorted")
