"""A suite with its own (tiny) simulator: a point agent on a table of coloured dots, told which
dot to reach. Physics and rendering are numpy: a plug-in suite needs no engine of the harness's.

Targets are the colours red, green and blue; the source tasks (pretraining) are yellow and cyan,
so a pretrained policy has seen the skill but not the target colours.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from harness.api import SUITES, ActionSpec, ObsSpec, Suite, SuiteConfig, Task, UsageError, episode_seed

COLOURS = {
    "red": (220, 40, 40),
    "green": (40, 190, 60),
    "blue": (50, 80, 230),
    "yellow": (230, 210, 40),
    "cyan": (40, 200, 210),
}
TARGETS, SOURCES = ("red", "green", "blue"), ("yellow", "cyan")


@dataclass
class DotsConfig(SuiteConfig):
    """Dots on the table, agent speed, how close counts as reached."""

    num_dots: int = 3
    speed: float = 0.08  # table units per step at full action
    reach_radius: float = 0.12
    max_episode_steps: int = 40

    def validate(self) -> None:
        if not 2 <= self.num_dots <= len(COLOURS):
            raise UsageError(f"suite.num_dots {self.num_dots} must be in [2, {len(COLOURS)}]")


class DotsEnv(gym.Env):
    """One task: reach the dot of ``task.params['colour']``; the others are distractors."""

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"

    def __init__(self, suite: DotsSuite, task: Task, image_size: int) -> None:
        self.suite, self.task, self.size = suite, task, image_size
        self.instruction = task.instruction
        self.max_episode_steps = task.max_episode_steps
        self.observation_space = gym.spaces.Dict(
            {
                "images": gym.spaces.Dict({"top": gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)}),
                "state": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _colours(self) -> list[str]:
        own = self.task.params["colour"]
        others = [c for c in COLOURS if c != own]
        return [own, *others[: self.suite.cfg.num_dots - 1]]

    def render(self) -> np.ndarray:
        n = self.size
        img = np.full((n, n, 3), 235, np.uint8)
        ys, xs = np.mgrid[0:n, 0:n]
        to_px = lambda p: (p + 1) / 2 * (n - 1)  # noqa: E731  table [-1, 1] -> pixels
        for colour, pos in zip(self.colours, self.dots):
            cx, cy = to_px(pos)
            img[(xs - cx) ** 2 + (ys - cy) ** 2 <= (0.09 * n) ** 2] = COLOURS[colour]
        ax, ay = to_px(self.agent)
        img[(xs - ax) ** 2 + (ys - ay) ** 2 <= (0.05 * n) ** 2] = (20, 20, 20)
        return img

    def _obs(self) -> dict[str, Any]:
        return {"images": {"top": self.render()}, "state": self.agent.astype(np.float32)}

    def is_success(self) -> bool:
        return bool(np.linalg.norm(self.agent - self.dots[0]) <= self.suite.cfg.reach_radius)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        s = episode_seed(self.suite.name, self.task.id, seed, options)
        super().reset(seed=s)
        rng = np.random.default_rng(s)
        self.colours = self._colours()
        rng.shuffle(self.colours[1:])
        # dots on a ring of slots so no two overlap; the agent starts near the centre
        slots = rng.permutation(8)[: len(self.colours)]
        angles = slots * (2 * np.pi / 8) + rng.uniform(-0.2, 0.2, len(slots))
        self.dots = np.stack([0.7 * np.cos(angles), 0.7 * np.sin(angles)], 1)
        self.agent = rng.uniform(-0.2, 0.2, 2)
        self._t = 0
        return self._obs(), {"is_success": self.is_success(), "instruction": self.instruction, "init_seed": s}

    def step(self, action: np.ndarray):
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        self.agent = np.clip(self.agent + self.suite.cfg.speed * a, -1.0, 1.0)
        self._t += 1
        success = self.is_success()
        truncated = self._t >= self.max_episode_steps and not success
        return self._obs(), float(success), success, truncated, {"is_success": success, "instruction": self.instruction}


class DotsExpert:
    """Heads straight for the named dot at full speed, slowing inside the last step."""

    def reset(self, env: gym.Env) -> None:
        pass

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray:
        e = env.unwrapped
        delta = (e.dots[0] - e.agent) / e.suite.cfg.speed
        return np.clip(delta / max(1.0, float(np.abs(delta).max())), -1.0, 1.0).astype(np.float32)


@SUITES.register("dots")
class DotsSuite(Suite):
    """Dots: a point agent reaches the coloured dot its instruction names (example plug-in)."""

    Config = DotsConfig
    expert_version = "1"

    def _tasks(self, colours: tuple[str, ...]) -> list[Task]:
        return [Task(f"reach-{c}", f"move to the {c} dot", self.cfg.max_episode_steps, {"colour": c}) for c in colours]

    def tasks(self) -> list[Task]:
        return self._tasks(TARGETS)

    def source_tasks(self) -> list[Task]:
        return self._tasks(SOURCES)

    def action_spec(self) -> ActionSpec:
        return ActionSpec(2, (-1.0, -1.0), (1.0, 1.0))

    def obs_spec(self, image_size: int) -> ObsSpec:
        return ObsSpec(("top",), image_size, 2)

    def make_env(self, task: Task, image_size: int, variant: str | None = None) -> gym.Env:
        self.check_variant(variant)
        return DotsEnv(self, task, image_size)

    def expert(self, task: Task) -> DotsExpert:
        return DotsExpert()
