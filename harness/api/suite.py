"""The suite contract: tasks, environments, experts. Suites know nothing about models."""

from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from harness.api.specs import ActionSpec, ObsSpec, Task

SPLITS = ("demo", "val", "eval")  # demonstrations; validation (choosing a recipe); evaluation (reporting)


def init_seed(suite: str, task_id: str, split: str, index: int) -> int:
    """Seed of one initial state: a pure function of (suite, task, split, index).

    It depends on nothing else (not on batch size, not on when other episodes end), and the
    demonstration, validation and evaluation splits never share a state.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    digest = hashlib.sha256(f"{suite}/{task_id}/{split}/{index}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def episode_seed(suite: str, task_id: str, seed: int | None, options: dict[str, Any] | None) -> int:
    """The seed an env's ``reset(seed=..., options={"init_index": i, "split": ...})`` starts from:
    an explicit seed, else the seed of initial state ``i`` of that split (default: eval, 0)."""
    if seed is not None:
        return seed
    options = options or {}
    return init_seed(suite, task_id, options.get("split", "eval"), int(options.get("init_index", 0)))


@dataclass(frozen=True)
class ActionMap:
    """How a robot's actuators read the policy's action vector: ``robot[j] = signs[j] * action[perm[j]]``,
    then the first two commands turned by ``turn_deg`` (a mixing of two actuators).

    A suite's target tasks may run on a *rewired* robot whose motor interface takes the action
    dimensions in another order and sign (a new robot setup with its own action convention): the
    observations look the same, the meaning of the action does not. Experts compute robot-side
    commands and hand the policy-side action back through :meth:`to_policy`. On two actuators a turn
    of 90 degrees is the rewiring (-a_1, a_0); a smaller turn is a milder version of it.
    """

    perm: tuple[int, ...]
    signs: tuple[float, ...]
    turn_deg: float = 0.0

    @classmethod
    def identity(cls, dim: int) -> ActionMap:
        return cls(tuple(range(dim)), (1.0,) * dim)

    @property
    def is_identity(self) -> bool:
        plain = self.perm == tuple(range(len(self.perm))) and all(s == 1.0 for s in self.signs)
        return plain and self.turn_deg == 0.0

    def _turn(self, x: np.ndarray, deg: float) -> np.ndarray:
        if deg == 0.0:
            return x
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        out = np.array(x, dtype=np.float64)
        out[0], out[1] = c * x[0] - s * x[1], s * x[0] + c * x[1]
        return out

    def to_robot(self, action: np.ndarray) -> np.ndarray:
        return self._turn(np.asarray(action)[list(self.perm)] * np.asarray(self.signs), self.turn_deg)

    def to_policy(self, command: np.ndarray) -> np.ndarray:
        out = np.empty_like(np.asarray(command, dtype=np.float64))
        out[list(self.perm)] = self._turn(np.asarray(command, dtype=np.float64), -self.turn_deg) / np.asarray(
            self.signs
        )
        return out

    def scaled(self, gain: float) -> ActionMap:
        """The same interface on actuators ``gain`` times as strong."""
        return ActionMap(self.perm, tuple(gain * s for s in self.signs), self.turn_deg)

    def turned(self, deg: float) -> ActionMap:
        """The same interface with its first two commands turned by ``deg`` more."""
        return ActionMap(self.perm, self.signs, self.turn_deg + deg)


def rate_limited(previous: np.ndarray | None, target: np.ndarray, max_change: float) -> np.ndarray:
    """``target`` with each dimension moved at most ``max_change`` from ``previous``: a scripted
    expert's commands ramp as a teleoperator's do instead of jumping at every waypoint switch."""
    if previous is None:
        return np.clip(target, -max_change, max_change)
    return previous + np.clip(target - previous, -max_change, max_change)


# Suite settings added after demonstrations and checkpoints were cached, with the value that does what
# the suite did before they existed: at that value they stay out of the cache keys.
CONFIG_SINCE_ADDED = {"shift": "cold", "target_gain": 1.0, "target_turn": 0.0}

EMBODIMENTS = ("rewired", "source")  # the robot target tasks run on; source tasks always use "source"


class Expert(Protocol):
    """A scripted or planned controller with privileged access to its own suite's env."""

    def reset(self, env: gym.Env) -> None: ...

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray: ...


@dataclass
class SuiteConfig:
    """Config every suite shares."""

    cameras: tuple[str, ...] = ()  # empty: the suite's default cameras
    max_episode_steps: int | None = None  # None: the suite's own limit (Suite.default_max_steps)


class Suite(ABC):
    """A set of tasks with a gymnasium env per task and an expert that produces demonstrations.

    The env's observation is ``{"images": {camera: HxWx3 uint8}, "state": float32 vector}``;
    ``info["is_success"]`` is the simulator's own success check; ``env.unwrapped.instruction``
    is the task's instruction. ``reset(options={"init_index": i, "split": "eval"})`` puts the
    simulator in initial state ``i`` of that split, reproducibly.
    """

    Config = SuiteConfig
    expert_version: str = "1"
    observation_version: str = "1"  # bumped when what an observation holds changes (stale demo caches)
    control_hz: float = 0.0
    num_eval_states: int = 50  # initial states available per task for evaluation
    target_only_fields: tuple[str, ...] = ()  # config fields that change target tasks only
    # Harness config values this suite's cells start from ("data.demos_per_task": 30, ...), under
    # every profile: a manipulation suite needs more demonstrations and steps than a reacher.
    defaults: dict[str, Any] = {}
    # Sub-tasks per episode when the suite is scored CALVIN's way (average number completed, 0..n);
    # 0: success rate only.
    chain_length: int = 0
    primary_metric: str = "success"  # what ranks methods on this suite: "success" or "avg_len" (chains)
    default_max_steps: int = 100  # episode limit unless suite.max_episode_steps says otherwise
    default_cameras: tuple[str, ...] = ()  # cameras unless suite.cameras says otherwise
    # Robustness perturbations the suite's envs apply to themselves (see suites.variants.PERTURBATIONS).
    perturbations: tuple[str, ...] = ()
    # Target shifts (``suite.shift``) the suite defines: how far its targets lie from what the
    # pretrained policy knows. ``cold``: a new robot or new objects, zero-shot near 0; ``warm``: a
    # shift a pretrained policy partly survives (the paper's regime). ``shift_defaults`` holds each
    # shift's own harness config values (its pretraining, say), layered over ``defaults``.
    shifts: tuple[str, ...] = ("cold",)
    shift_defaults: dict[str, dict[str, Any]] = {}

    def config_key(self, tasks: list[Task]) -> dict[str, Any]:
        """The suite's config as it bears on ``tasks`` (a cache key part): fields that change
        target tasks only are left out when ``tasks`` are all source tasks, so pretraining and its
        demonstrations are shared across them."""
        from dataclasses import asdict

        cfg = asdict(self.cfg)
        for key, before in CONFIG_SINCE_ADDED.items():  # at their old value, caches keep the keys they had
            if key in cfg and cfg[key] == before:
                del cfg[key]
        sources = {t.id for t in self.source_tasks()}
        if all(t.id in sources for t in tasks):
            cfg = {k: v for k, v in cfg.items() if k not in self.target_only_fields}
        return cfg

    def __init__(self, cfg: Any = None) -> None:
        self.cfg = cfg if cfg is not None else self.Config()

    @property
    def name(self) -> str:
        return getattr(type(self), "registry_name", type(self).__name__)

    @abstractmethod
    def tasks(self) -> list[Task]:
        """All tasks of the suite, in a fixed order (cheap: no simulator is loaded)."""

    def source_tasks(self) -> list[Task]:
        """Tasks for pretraining backbones, disjoint from :meth:`tasks` (the adaptation targets).
        Empty when the suite defines none."""
        return []

    def segments(self, task: Task, traj: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
        """A demonstration as the (instruction, trajectory) pieces a policy trains on: the whole
        episode by default; a chain suite cuts it per sub-task."""
        return [(task.instruction, traj)]

    @property
    def max_steps(self) -> int:
        """The episode limit of this suite's tasks."""
        return self.cfg.max_episode_steps or self.default_max_steps

    def cameras(self) -> tuple[str, ...]:
        """The cameras observations hold, in order."""
        return tuple(self.cfg.cameras) or self.default_cameras

    def variants(self) -> tuple[str, ...]:
        """Robustness variants this suite supports (see :mod:`suites.variants`): ``unseen-task``
        needs nothing of the env (the harness holds tasks out); a suite whose envs perturb
        themselves lists the perturbations it implements in ``perturbations``."""
        return ("unseen-task", *self.perturbations)

    def check_variant(self, variant: str | None) -> None:
        if variant is not None and variant not in self.variants():
            from harness.api.errors import UsageError

            raise UsageError(f"unknown variant {variant!r} for suite {self.name}; valid: {', '.join(self.variants())}")

    def heldout_tasks(self) -> list[Task]:
        """Tasks the ``unseen-task`` variant keeps out of training and evaluates: the last quarter
        (at least one), so each held-out instruction recombines words the training tasks use."""
        tasks = self.tasks()
        return tasks[len(tasks) - max(1, len(tasks) // 4) :]

    def all_instructions(self) -> tuple[str, ...]:
        """Every instruction a policy of this suite may see, once: targets first, then sources (a
        source task may share its target's instruction, in another scene)."""
        return tuple(dict.fromkeys(t.instruction for t in [*self.tasks(), *self.source_tasks()]))

    @abstractmethod
    def action_spec(self) -> ActionSpec:
        """The action space (dimension and bounds)."""

    @abstractmethod
    def obs_spec(self, image_size: int) -> ObsSpec:
        """Cameras and state dimension of observations at this image size."""

    @abstractmethod
    def make_env(self, task: Task, image_size: int, variant: str | None = None) -> gym.Env:
        """A gymnasium env for ``task`` rendering ``image_size`` square images, under a robustness
        ``variant`` of :meth:`variants` (None: the training distribution).

        The env may offer ``switch_task(task) -> bool``: play ``task`` from its next reset on, in
        the same simulator and renderer, exactly as a fresh env of ``task`` would; False when it
        cannot (another scene), and evaluation builds a fresh env instead."""

    def env_for(
        self, task: Task, image_size: int, current: gym.Env | None = None, variant: str | None = None
    ) -> gym.Env:
        """An env for ``task``: ``current`` (an env of this suite at this size and variant) switched to
        it when it offers ``switch_task`` and can, else a fresh one (``current`` closed)."""
        switch = getattr(current.unwrapped, "switch_task", None) if current is not None else None
        if switch is not None and switch(task):
            return current
        if current is not None:
            current.close()
        return self.make_env(task, image_size, variant=variant)

    @abstractmethod
    def expert(self, task: Task) -> Expert:
        """The expert for ``task``."""

    def task(self, task_id: str) -> Task:
        for t in [*self.tasks(), *self.source_tasks()]:
            if t.id == task_id:
                return t
        from harness.api.errors import UsageError

        raise UsageError(
            f"unknown task {task_id!r} in suite {self.name}; valid: {', '.join(t.id for t in self.tasks())}"
        )

    def protocol(self) -> dict[str, Any]:
        """Protocol constants recorded with every result."""
        return {
            "control_hz": self.control_hz,
            "expert_version": self.expert_version,
            "observation_version": self.observation_version,
            "num_eval_states": self.num_eval_states,
            "max_episode_steps": {t.id: t.max_episode_steps for t in self.tasks()},
        }
