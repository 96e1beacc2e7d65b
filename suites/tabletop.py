"""What the tabletop suites share (LIBERO-style on robosuite, SIMPLER-style on ManiSkill): a Panda
moved by 7-D end-effector deltas, proprio of its pose and fingers, objects that may start turned,
and envs that implement every robustness perturbation. A new tabletop simulator suite writes only
its cameras, episode limit, env, expert and tasks."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from harness.api.specs import ActionSpec, ObsSpec, Task
from harness.api.suite import ActionMap, Suite, SuiteConfig, episode_seed
from suites.variants import PERTURBATIONS


@dataclass
class TabletopConfig(SuiteConfig):
    """Settings every tabletop suite has."""

    object_yaw: float = 0.4  # initial yaw of each object (plates excepted) drawn in [-object_yaw, object_yaw] rad
    # How far the targets lie from pretraining (``Suite.shifts``): "cold" (pretrained on other
    # objects and scenes) or, where the suite has it, "warm" (pretrained on the same tasks on a robot
    # whose x/y translation commands are turned by ``target_turn`` degrees).
    shift: str = "cold"
    target_turn: float = 0.0  # the target robot's x/y translation turned by this many degrees

    def validate(self) -> None:
        from harness.api.errors import UsageError

        if not 0.0 <= self.object_yaw <= 0.785:
            raise UsageError(
                f"suite.object_yaw {self.object_yaw:g} must be in [0, 0.785] rad (a cube repeats every 90 deg)"
            )
        if not -180.0 <= self.target_turn <= 180.0:
            raise UsageError(f"suite.target_turn {self.target_turn:g} must be in [-180, 180] degrees")


class TabletopSuite(Suite):
    """A Panda tabletop suite: actions are position, rotation and gripper deltas in [-1, 1] at 20 Hz
    (the simulator's controller fixes their units); a task's parameters hold its objects under
    ``scene_key`` and its goals."""

    Config = TabletopConfig
    control_hz = 20.0
    observation_version = "2"  # 2: gripper orientation relative to the downward pose (no sign flips)
    perturbations = PERTURBATIONS  # the envs implement them all
    scene_key = "scene"
    target_only_fields = ("target_turn",)  # the pretraining robot is never turned

    @property
    def state_dim(self) -> int:
        # end-effector position, orientation (rotation vector from the downward gripper), two fingers
        return 8

    def action_spec(self) -> ActionSpec:
        return ActionSpec(7, (-1.0,) * 7, (1.0,) * 7)

    def obs_spec(self, image_size: int) -> ObsSpec:
        return ObsSpec(self.cameras(), image_size, self.state_dim)

    def action_map(self, task: Task) -> ActionMap:
        """How the robot of ``task`` reads the policy's action: the pretraining robot's, with its x/y
        translation turned by ``suite.target_turn`` on target tasks."""
        plain = ActionMap.identity(self.action_spec().dim)
        turn = getattr(self.cfg, "target_turn", 0.0)  # suites on another config (real LIBERO) never turn
        if turn == 0.0 or task.id in {t.id for t in self.source_tasks()}:
            return plain
        return plain.turned(turn)

    def warm_sources(self) -> list[Task]:
        """The target tasks themselves as pretraining tasks (``source-<id>``), on the pretraining
        robot: what a ``warm`` shift pretrains on."""
        return [dataclasses.replace(t, id=f"source-{t.id}") for t in self.tasks()]

    def _task(self, tid: str, instruction: str, objects: list[dict], goals: list[tuple], **params: Any) -> Task:
        return Task(tid, instruction, self.max_steps, {self.scene_key: objects, "goals": goals, **params})


class TabletopTaskEnv(gym.Env):
    """The gymnasium side every tabletop simulator's env shares: spaces, seeding an initial state
    from ``reset(options={"init_index": i, "split": ...})``, clipping actions, counting steps to the
    episode limit, and the info dict. A simulator's env writes ``_reset_sim(seed, rng)`` and
    ``_step_sim(action)`` (each returning the observation dict), ``is_success()`` and ``close()``;
    ``_info()`` may add keys and ``_truncated()`` other limits."""

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"
    action_dtype: Any = np.float64  # what the simulator's controller takes

    def __init__(self, suite: TabletopSuite, task: Task, image_size: int, variant: str | None = None) -> None:
        suite.check_variant(variant)
        self.suite, self.task, self.image_size, self.variant = suite, task, image_size, variant
        self.instruction = task.instruction
        self.cameras = suite.cameras()
        self.max_episode_steps = task.max_episode_steps
        self.observation_space = gym.spaces.Dict(
            {
                "images": gym.spaces.Dict(
                    {c: gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8) for c in self.cameras}
                ),
                "state": gym.spaces.Box(-np.inf, np.inf, (suite.state_dim,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (suite.action_spec().dim,), np.float32)
        self.action_map = suite.action_map(task)  # experts hand back action_map.to_policy(command)
        self._t = 0

    def _reset_sim(self, seed: int, rng: np.random.Generator) -> dict[str, Any]:
        raise NotImplementedError

    def _step_sim(self, action: np.ndarray) -> dict[str, Any]:
        raise NotImplementedError

    def is_success(self) -> bool:
        raise NotImplementedError

    def _info(self) -> dict[str, Any]:
        return {"is_success": self.is_success(), "instruction": self.instruction}

    def _truncated(self) -> bool:
        return self._t >= self.max_episode_steps

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        s = episode_seed(self.suite.name, self.task.id, seed, options)
        super().reset(seed=s)
        obs = self._reset_sim(s, np.random.default_rng(s))
        self._t = 0
        return obs, {**self._info(), "init_seed": s}

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        if not self.action_map.is_identity:
            action = np.clip(self.action_map.to_robot(action), -1.0, 1.0)
        obs = self._step_sim(action.astype(self.action_dtype))
        self._t += 1
        info = self._info()
        success = info["is_success"]
        return obs, float(success), success, self._truncated() and not success, info
