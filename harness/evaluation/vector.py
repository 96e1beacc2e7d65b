"""Envs for evaluation: groups of task envs, stepped in subprocesses by gymnasium's AsyncVectorEnv.

Each worker process holds a group of ``k`` envs (one simulator each) that can play any task of
the suite; the policy sees one batch of ``workers * k`` observations. Grouping keeps the process
count at the core count while the policy batch stays wide (a robosuite env costs ~0.9 GB for its
first instance in a process and ~0.2 GB for each further one). Episodes are assigned per slot
through ``set_attr("next_episodes", ...)`` followed by a masked reset, so each slot starts its own
initial state; a slot with nothing left to run goes idle and is not stepped.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from harness.api.suite import Suite

Episode = tuple[str, int, str]  # task id, initial-state index, split
CONTINUE = ("", -1, "continue")  # a slot's marker for "keep running the current episode"


@contextmanager
def worker_env():
    """Environment variables that processes spawned inside this block inherit: one thread each
    (several workers share the cores; an env step is single-threaded anyway)."""
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update({k: "1" for k in saved})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _spaces(suite: Suite, image_size: int, k: int) -> tuple[gym.spaces.Dict, gym.spaces.Box]:
    spec, act = suite.obs_spec(image_size), suite.action_spec()
    obs = gym.spaces.Dict(
        {
            "images": gym.spaces.Dict(
                {c: gym.spaces.Box(0, 255, (k, image_size, image_size, 3), np.uint8) for c in spec.cameras}
            ),
            "state": gym.spaces.Box(-np.inf, np.inf, (k, spec.state_dim), np.float32),
        }
    )
    low, high = np.array(act.low, np.float32), np.array(act.high, np.float32)
    return obs, gym.spaces.Box(np.tile(low, (k, 1)), np.tile(high, (k, 1)))


class EnvGroup(gym.Env):
    """``k`` slots, each an env of the suite that switches task (rebuilding its simulator) on demand.

    ``reset`` starts ``self.next_episodes[i]`` in slot ``i`` (None: that slot goes idle); ``step``
    takes a (k, A) action and steps the busy slots only. Info carries per-slot ``is_success``,
    ``busy`` and ``completed`` (sub-tasks of a chain done so far; 0 elsewhere).
    """

    metadata = {"render_modes": []}

    def __init__(self, suite: Suite, image_size: int, k: int, variant: str | None = None) -> None:
        self.suite, self.image_size, self.k, self.variant = suite, image_size, k, variant
        self.observation_space, self.action_space = _spaces(suite, image_size, k)
        self.envs: list[gym.Env | None] = [None] * k
        self.tasks: list[str | None] = [None] * k
        self.busy = np.zeros(k, bool)
        self.next_episodes: list[Episode | None] = [CONTINUE] * k
        self._obs = self.observation_space.sample()
        for c in self._obs["images"]:
            self._obs["images"][c][:] = 0
        self._obs["state"][:] = 0

    def _env(self, i: int, task_id: str) -> gym.Env:
        if self.tasks[i] != task_id:
            self.envs[i] = self.suite.env_for(self.suite.task(task_id), self.image_size, self.envs[i], self.variant)
            self.tasks[i] = task_id
        return self.envs[i]

    def _put(self, i: int, obs: dict[str, Any]) -> None:
        for c, im in obs["images"].items():
            self._obs["images"][c][i] = im
        self._obs["state"][i] = obs["state"]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        for i, episode in enumerate(self.next_episodes):
            if episode == CONTINUE:  # mid-episode: keep going
                continue
            if episode is None:
                self.busy[i] = False
                continue
            task_id, index, split = episode
            obs, _ = self._env(i, task_id).reset(options={"init_index": index, "split": split})
            self._put(i, obs)
            self.busy[i] = True
        self.next_episodes = [CONTINUE] * self.k
        return self._obs, {"busy": self.busy.copy()}

    def step(self, action: np.ndarray):
        success = np.zeros(self.k, bool)
        done = np.zeros(self.k, bool)
        completed = np.zeros(self.k, np.int64)
        for i in np.flatnonzero(self.busy):
            obs, _, terminated, truncated, info = self.envs[i].step(action[i])
            self._put(i, obs)
            success[i] = bool(info["is_success"])
            done[i] = terminated or truncated
            completed[i] = int(info.get("completed", 0))
        info = {"is_success": success, "slot_done": done, "busy": self.busy.copy(), "completed": completed}
        return self._obs, 0.0, False, False, info

    def close(self) -> None:
        for env in self.envs:
            if env is not None:
                env.close()
        self.envs = [None] * self.k


class SlotVector:
    """``workers`` EnvGroups of ``k`` slots as one flat batch of ``n = workers * k`` slots.

    ``workers == 0`` runs one group in this process (no subprocess); otherwise each group lives in
    its own spawned process (a fork would copy this process's GL contexts and torch threads), so a
    script that evaluates with workers needs the usual ``if __name__ == "__main__":`` guard.
    """

    def __init__(self, suite: Suite, image_size: int, n: int, workers: int, variant: str | None = None) -> None:
        groups = max(1, workers)
        self.k = -(-n // groups)
        self.n = groups * self.k
        make = partial(EnvGroup, suite, image_size, self.k, variant)
        if workers == 0:
            self.vec = SyncVectorEnv([make], autoreset_mode=AutoresetMode.DISABLED)
        else:
            with worker_env():
                self.vec = AsyncVectorEnv(
                    [make] * groups, shared_memory=True, context="spawn", autoreset_mode=AutoresetMode.DISABLED
                )
        self.groups = groups
        self.obs: dict[str, Any] | None = None

    def _flat(self, obs: dict[str, Any]) -> dict[str, Any]:
        return {
            "images": {c: v.reshape(self.n, *v.shape[2:]).copy() for c, v in obs["images"].items()},
            "state": obs["state"].reshape(self.n, -1).copy(),
        }

    def start(self, episodes: dict[int, Episode | None]) -> dict[str, Any]:
        """Start (or idle, for None) the given slots; return the flat observations of all slots."""
        per_group: list[list[Episode | None]] = [[CONTINUE] * self.k for _ in range(self.groups)]
        mask = np.zeros(self.groups, bool)
        for slot, episode in episodes.items():
            g, i = divmod(slot, self.k)
            per_group[g][i] = episode
            mask[g] = True
        self.vec.set_attr("next_episodes", per_group)
        obs, _ = self.vec.reset(options={"reset_mask": mask})
        self.obs = self._flat(obs)
        return self.obs

    def step(self, actions: np.ndarray) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray]:
        """Observations, success, done and sub-tasks completed, per slot."""
        obs, _, _, _, info = self.vec.step(actions.reshape(self.groups, self.k, -1))
        self.obs = self._flat(obs)
        flat = lambda key: np.asarray(info[key]).reshape(self.n)  # noqa: E731
        return self.obs, flat("is_success"), flat("slot_done"), flat("completed")

    def close(self) -> None:
        self.vec.close()
