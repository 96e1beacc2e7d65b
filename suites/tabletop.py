"""What the tabletop suites share (LIBERO-style on robosuite, SIMPLER-style on ManiSkill): a Panda
moved by 7-D end-effector deltas, proprio of its pose and fingers, objects that may start turned,
and envs that implement every robustness perturbation. A new tabletop simulator suite writes only
its cameras, episode limit, env, expert and tasks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from harness.specs import ActionSpec, ObsSpec, Task
from suites.base import Suite, SuiteConfig
from suites.variants import PERTURBATIONS


@dataclass
class TabletopConfig(SuiteConfig):
    """Settings every tabletop suite has."""

    object_yaw: float = 0.4  # initial yaw of each object (plates excepted) drawn in [-object_yaw, object_yaw] rad

    def validate(self) -> None:
        if not 0.0 <= self.object_yaw <= 0.785:
            from harness.errors import UsageError

            raise UsageError(
                f"suite.object_yaw {self.object_yaw:g} must be in [0, 0.785] rad (a cube repeats every 90 deg)"
            )


class TabletopSuite(Suite):
    """A Panda tabletop suite: actions are position, rotation and gripper deltas in [-1, 1] at 20 Hz
    (the simulator's controller fixes their units); a task's parameters hold its objects under
    ``scene_key`` and its goals."""

    Config = TabletopConfig
    control_hz = 20.0
    observation_version = "2"  # 2: gripper orientation relative to the downward pose (no sign flips)
    perturbations = PERTURBATIONS  # the envs implement them all
    scene_key = "scene"

    @property
    def state_dim(self) -> int:
        # end-effector position, orientation (rotation vector from the downward gripper), two fingers
        return 8

    def action_spec(self) -> ActionSpec:
        return ActionSpec(7, (-1.0,) * 7, (1.0,) * 7)

    def obs_spec(self, image_size: int) -> ObsSpec:
        return ObsSpec(self.cameras(), image_size, self.state_dim)

    def _task(self, tid: str, instruction: str, objects: list[dict], goals: list[tuple], **params: Any) -> Task:
        return Task(tid, instruction, self.max_steps, {self.scene_key: objects, "goals": goals, **params})
