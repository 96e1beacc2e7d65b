"""Plain data types shared by suites, backbones and methods (no simulator, no model code)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ActionSpec:
    """The action space a suite declares: dimension and per-dimension bounds."""

    dim: int
    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.low) != self.dim or len(self.high) != self.dim:
            raise ValueError(f"action bounds must have {self.dim} entries")

    def clip(self, action: np.ndarray) -> np.ndarray:
        return np.clip(action, np.asarray(self.low), np.asarray(self.high))


@dataclass(frozen=True)
class ObsSpec:
    """What a policy observes: camera images (HxWx3 uint8) and a proprio/state vector."""

    cameras: tuple[str, ...]
    image_size: int
    state_dim: int


@dataclass(frozen=True)
class Task:
    """One task of a suite: id, language instruction, episode limit and its own parameters.

    A chain of sub-tasks (CALVIN's protocol) lists their instructions in ``subtasks``: the policy
    is given ``subtasks[k]`` once k of them are done (the env's ``info["completed"]``), and
    ``instruction`` is the whole chain's description."""

    id: str
    instruction: str
    max_episode_steps: int
    params: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    subtasks: tuple[str, ...] = ()

    def instruction_at(self, completed: int) -> str:
        """The instruction a policy is given after ``completed`` sub-tasks."""
        return self.subtasks[min(completed, len(self.subtasks) - 1)] if self.subtasks else self.instruction


@dataclass(frozen=True)
class PolicySpec:
    """Everything a backbone is built from: observations, instructions it may see, actions."""

    obs: ObsSpec
    action: ActionSpec
    instructions: tuple[str, ...]


# AdamW's implementations a training config may choose (``train.optimizer_impl``; methods build theirs with it).
OPTIMIZER_IMPLS = ("auto", "loop", "foreach", "fused")
