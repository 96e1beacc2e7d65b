"""Expert demonstrations: generated once per content key, cached as robomimic-layout HDF5.

Layout: ``data/demo_<k>/obs/<key>`` (``image_<camera>`` as TxHxWx3 uint8, ``state`` as Txd),
``data/demo_<k>/actions`` (TxA), attributes ``instruction``, ``task_id``, ``seed``,
``init_index``, ``success``, ``num_samples``; ``data`` carries the key's inputs and a
``complete`` flag written last, so a file cut short by a crash is detected as corrupt. Beside
each file, ``<key>.sha256`` holds the file's SHA-256, checked on every load: damage inside a
dataset (which HDF5 would read back silently as other numbers) regenerates the file too.
"""

from __future__ import annotations

import hashlib
import json
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from harness.api.errors import HarnessError
from harness.api.files import write_atomically
from harness.api.specs import Task
from harness.api.suite import Suite
from harness.progress import progress

FORMAT_VERSION = 2  # 2: a checksum file beside each cache file
MAX_ATTEMPTS_PER_DEMO = 5  # failed expert episodes are dropped; give up after this many per kept demo


@dataclass
class Trajectory:
    """One demonstration in memory. ``actions`` is None once the split has removed them."""

    task_id: str
    instruction: str
    images: dict[str, np.ndarray]  # camera -> (T, H, W, 3) uint8
    state: np.ndarray  # (T, d) float32
    actions: np.ndarray | None  # (T, A) float32
    init_index: int
    seed: int

    def __len__(self) -> int:
        return len(self.state)


def cache_key(suite: Suite, tasks: list[Task], count: int, image_size: int) -> str:
    """Content key of a demo set: suite, its config, tasks, count, image size, expert version."""
    blob = json.dumps(
        {
            "format": FORMAT_VERSION,
            "suite": suite.name,
            "suite_cfg": suite.config_key(tasks),
            "tasks": [[t.id, t.instruction, t.max_episode_steps, t.params] for t in tasks],  # params: layouts, goals
            "count": count,
            "image_size": image_size,
            "expert": suite.expert_version,
            "observation": suite.observation_version,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _rollout(suite: Suite, env, task: Task, index: int) -> tuple[dict[str, Any], bool]:
    expert = suite.expert(task)
    obs, info = env.reset(options={"init_index": index, "split": "demo"})
    expert.reset(env)
    images: dict[str, list] = {c: [] for c in obs["images"]}
    states, actions, completed = [], [], []
    success = False
    for _ in range(task.max_episode_steps):
        action = np.asarray(expert.act(env, obs), np.float32)
        for c, im in obs["images"].items():
            images[c].append(im)
        states.append(obs["state"])
        actions.append(action)
        completed.append(info.get("completed", 0))  # sub-tasks done before this step (chains)
        obs, _, terminated, truncated, info = env.step(action)
        success = bool(info["is_success"])
        if terminated or truncated:
            break
    return {
        "images": {c: np.stack(v) for c, v in images.items()},
        "state": np.stack(states).astype(np.float32),
        "actions": np.stack(actions).astype(np.float32),
        "completed": np.asarray(completed, np.int64),
    }, success


def _task_demos(
    suite: Suite, task: Task, count: int, image_size: int, stop_at_tries: int | None = None, env=None
) -> tuple[list[tuple[int, dict]], int]:
    """Roll the expert on ``task`` until ``count`` successes (or ``stop_at_tries`` tries, to measure
    its success rate); return the successes (with their index) and the tries. In ``env`` when given
    (the caller's, left open), else in an env of its own."""
    own = env is None
    env = suite.make_env(task, image_size) if own else env
    kept: list[tuple[int, dict]] = []
    index = 0
    try:
        while len(kept) < count and (stop_at_tries is None or index < stop_at_tries):
            if index >= count * MAX_ATTEMPTS_PER_DEMO:
                raise HarnessError(
                    f"expert of {suite.name}/{task.id} succeeded {len(kept)} times in {index} tries; "
                    f"cannot collect {count} demos"
                )
            traj, success = _rollout(suite, env, task, index)
            if success:
                kept.append((index, traj))
            index += 1
    finally:
        if own:
            env.close()
    return kept, index


def _rolled(
    suite: Suite, tasks: list[Task], count: int, image_size: int, workers: int, stop_at_tries: int | None = None
):
    """(task, kept, tries) per task in task order, from ``workers`` spawned processes (0: here)."""
    if workers <= 1 or len(tasks) == 1:
        env = None  # one env through the tasks where the suite's envs switch task (Suite.env_for)
        try:
            for task in tasks:
                env = suite.env_for(task, image_size, env)
                yield (task, *_task_demos(suite, task, count, image_size, stop_at_tries, env))
        finally:
            if env is not None:
                env.close()
        return
    import multiprocessing

    from harness.evaluation.vector import worker_env

    ctx = multiprocessing.get_context("spawn")  # a fork would copy GL contexts and torch's threads
    with worker_env():
        pool = ctx.Pool(min(workers, len(tasks)), initializer=_die_with_parent)
    try:
        results = [pool.apply_async(_task_demos, (suite, task, count, image_size, stop_at_tries)) for task in tasks]
        for task, res in zip(tasks, results):
            yield (task, *res.get())
        pool.close()
    except BaseException:
        # A Ctrl-C, a SIGTERM or a failed task stops the workers now: a ProcessPoolExecutor's exit
        # waited for every running task's demos (a CALVIN-style task: ~10 min) before the cell could end.
        pool.terminate()
        raise
    finally:
        pool.join()


def _die_with_parent() -> None:
    """A demo worker dies with the process that spawned it (Linux), so a cell killed with SIGKILL
    leaves no worker rolling the expert on its own."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def generate(
    suite: Suite, tasks: list[Task], count: int, image_size: int, path: Path, workers: int = 0
) -> dict[str, float]:
    """Roll the expert until ``count`` successful demos per task are kept; write them to ``path``.

    Tasks are rolled in ``workers`` processes; the file is written in task order, so its content
    does not depend on the worker count. Returns the expert's success rate per task (kept / tried).
    """
    from harness.api.suite import init_seed

    rates: dict[str, float] = {}
    digest = ""

    def write(tmp: Path) -> None:
        nonlocal digest
        k = 0
        with h5py.File(tmp, "w") as f, progress(total=count * len(tasks), desc=f"demos {suite.name}") as bar:
            data = f.create_group("data")
            for task, kept, tries in _rolled(suite, tasks, count, image_size, workers):
                for index, episode in kept:
                    for instruction, traj in suite.segments(task, episode):  # a chain: one per sub-task
                        g = data.create_group(f"demo_{k}")
                        obs = g.create_group("obs")
                        for c, im in traj["images"].items():
                            obs.create_dataset(f"image_{c}", data=im, compression="gzip", compression_opts=1)
                        obs.create_dataset("state", data=traj["state"])
                        g.create_dataset("actions", data=traj["actions"])
                        g.attrs.update(
                            instruction=instruction,
                            task_id=task.id,
                            init_index=index,
                            seed=init_seed(suite.name, task.id, "demo", index),
                            success=True,
                            num_samples=len(traj["actions"]),
                        )
                        k += 1
                bar.update(len(kept))
                rates[task.id] = len(kept) / tries
            data.attrs["env_args"] = json.dumps({"suite": suite.name, "image_size": image_size})
            data.attrs["expert_success"] = json.dumps(rates)
            data.attrs["total"] = k
            data.attrs["complete"] = True
        digest = file_digest(tmp)

    # Flushed to the disk and renamed into place: a full disk or a kill leaves no half-written cache.
    write_atomically(path, write)
    write_atomically(checksum_path(path), lambda tmp: tmp.write_text(digest + "\n"))
    return rates


def checksum_path(path: Path) -> Path:
    return path.with_suffix(".sha256")


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verify(path: Path) -> None:
    """Raises :class:`CorruptDemoFile` unless the file's SHA-256 matches the one written with it."""
    side = checksum_path(path)
    if not side.exists():
        raise CorruptDemoFile(f"{path} has no checksum file {side.name}")
    expected, actual = side.read_text().strip(), file_digest(path)
    if actual != expected:
        raise CorruptDemoFile(f"{path} does not match its checksum (sha256 {actual[:12]}, expected {expected[:12]})")


def load(path: Path) -> tuple[list[Trajectory], dict[str, float]]:
    """Read a demo file; raises :class:`CorruptDemoFile` when it is unreadable or incomplete."""
    try:
        with h5py.File(path, "r") as f:
            data = f["data"]
            if not data.attrs.get("complete", False):
                raise CorruptDemoFile(f"{path} is incomplete")
            total = int(data.attrs["total"])
            trajs = []
            for k in range(total):
                g = data[f"demo_{k}"]
                obs = g["obs"]
                images = {key[len("image_") :]: obs[key][()] for key in obs if key.startswith("image_")}
                trajs.append(
                    Trajectory(
                        task_id=str(g.attrs["task_id"]),
                        instruction=str(g.attrs["instruction"]),
                        images=images,
                        state=obs["state"][()],
                        actions=g["actions"][()],
                        init_index=int(g.attrs["init_index"]),
                        seed=int(g.attrs["seed"]),
                    )
                )
            rates = json.loads(data.attrs["expert_success"])
    except CorruptDemoFile:
        raise
    except Exception as exc:  # h5py raises OSError/KeyError/ValueError variants for damaged files
        raise CorruptDemoFile(f"{path} cannot be read ({type(exc).__name__}: {exc})") from exc
    return trajs, rates


def remove_stale_temporaries(path: Path) -> tuple[int, int]:
    """Delete what a writer killed mid-write (SIGKILL, power loss) left beside ``path`` and its
    checksum (``write_atomically``'s ``.tmp<pid>`` files); returns how many files and bytes. Call it only
    while holding ``path``'s lock: every live writer of ``path`` holds it, so none of these is in use.
    A killed LIBERO demo build leaves up to 185 MB that nothing would ever read or delete."""
    files = freed = 0
    for target in (path, checksum_path(path)):
        for stale in target.parent.glob(f"{target.name}.tmp*"):
            files, freed = files + 1, freed + stale.stat().st_size
            stale.unlink(missing_ok=True)
    return files, freed


class CorruptDemoFile(HarnessError):
    """A cached demo file that cannot be read back whole."""


def build_or_load(
    suite: Suite, tasks: list[Task], count: int, image_size: int, cache_dir: Path, log=print, workers: int = 0
) -> tuple[list[Trajectory], dict[str, float], Path]:
    """Cached demos for this content key; generated when missing, regenerated when corrupt."""
    key = cache_key(suite, tasks, count, image_size)
    path = cache_dir / suite.name / f"{key}.hdf5"
    path.parent.mkdir(parents=True, exist_ok=True)
    from filelock import FileLock

    # Cells started together wait for one of them to roll the expert instead of all rolling it.
    with FileLock(str(path) + ".lock"):
        files, freed = remove_stale_temporaries(path)
        if files:
            log(f"demos: removed {files} file(s), {freed / 2**20:.1f} MB, left by a killed writer of {path.name}")
        if path.exists():
            try:
                verify(path)
                trajs, rates = load(path)
                log(f"demos: cached {path} ({len(trajs)} trajectories)")
                return trajs, rates, path
            except CorruptDemoFile as exc:
                log(f"demos: cached file is corrupt, regenerating: {exc}")
                path.unlink()
        log(f"demos: generating {count} per task x {len(tasks)} tasks -> {path}")
        generate(suite, tasks, count, image_size, path, workers=workers)
    trajs, rates = load(path)
    return trajs, rates, path


def action_change(trajs: list[Trajectory]) -> float:
    """Mean over demonstrations of the mean L1 step-to-step change |a_t - a_t-1| (suite units):
    how smooth the expert is (a teleoperator's actions change little from one step to the next)."""
    per = [
        float(np.abs(np.diff(tr.actions, axis=0)).sum(-1).mean())
        for tr in trajs
        if tr.actions is not None and len(tr.actions) > 1
    ]
    return float(np.mean(per)) if per else float("nan")


def cached_expert_stats(cache_dir: Path, suite_name: str) -> list[dict[str, Any]]:
    """What each complete cached demo file of a suite measured of its expert: tasks, demos,
    success (kept / tried, mean over tasks), mean |a_t - a_t-1|, mean and longest length."""
    out = []
    for path in sorted((cache_dir / suite_name).glob("*.hdf5")):
        try:
            with h5py.File(path, "r") as f:
                data = f["data"]
                if not data.attrs.get("complete", False):
                    continue
                rates = json.loads(data.attrs["expert_success"])
                actions = [data[f"demo_{k}"]["actions"][()] for k in range(int(data.attrs["total"]))]
        except Exception:  # a damaged cache file says nothing about the expert
            continue
        changes = [float(np.abs(np.diff(a, axis=0)).sum(-1).mean()) for a in actions if len(a) > 1]
        lengths = [len(a) for a in actions]
        out.append(
            {
                "file": path.name,
                "tasks": sorted(rates),
                "demos": len(actions),
                "success": float(np.mean(list(rates.values()))),
                "action_change": float(np.mean(changes)),
                "mean_length": float(np.mean(lengths)),
                "max_length": int(max(lengths)),
            }
        )
    return out
