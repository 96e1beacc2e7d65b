"""Closed-loop evaluation: every task on its fixed evaluation initial states.

Episodes are stepped in lockstep in one process so the policy runs batched; each episode's
initial state comes from its own index only, so results do not depend on ``parallel_envs``.
"""
from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from adapters.base import Backbone
from harness.progress import progress
from harness.specs import PolicySpec, Task
from suites.base import Suite, init_seed


@dataclass
class EpisodeRecord:
    """One evaluation episode."""

    task: str
    init_index: int
    seed: int
    steps: int
    success: bool

    def to_dict(self) -> dict:
        return asdict(self)


def obs_to_batch(obs_list: list[dict], spec: PolicySpec, instruction_ids: list[int]) -> dict:
    images = np.stack([np.stack([o["images"][c] for c in spec.obs.cameras]) for o in obs_list])
    state = np.stack([o["state"] for o in obs_list]).astype(np.float32)
    return {
        "images": torch.from_numpy(images),
        "state": torch.from_numpy(state),
        "instruction": torch.tensor(instruction_ids, dtype=torch.long),
    }


class _Slot:
    """One env and the episode it is running."""

    def __init__(self, env) -> None:
        self.env = env
        self.index = -1
        self.steps = 0
        self.obs = None
        self.queue: deque = deque()
        self.frames: list[np.ndarray] | None = None


def evaluate(
    policy: Backbone,
    suite: Suite,
    tasks: list[Task],
    spec: PolicySpec,
    *,
    episodes_per_task: int,
    parallel_envs: int,
    image_size: int,
    max_episode_steps: int | None = None,
    videos_per_task: int = 0,
    video_dir: Path | None = None,
) -> list[EpisodeRecord]:
    """Run ``episodes_per_task`` episodes per task (initial states 0..n-1); return the records."""
    policy.eval()
    records: list[EpisodeRecord] = []
    with progress(total=episodes_per_task * len(tasks), desc="eval") as bar:
        for task in tasks:
            records += _evaluate_task(
                policy, suite, task, spec, episodes_per_task, parallel_envs, image_size,
                max_episode_steps or task.max_episode_steps, videos_per_task, video_dir, bar,
            )
    return records


def _evaluate_task(policy, suite, task, spec, n, parallel, image_size, max_steps, n_videos, video_dir, bar):
    instruction_id = spec.instructions.index(task.instruction)
    pending = deque(range(n))
    slots = [_Slot(suite.make_env(task, image_size)) for _ in range(min(parallel, n))]
    records, videos = [], {}

    def start(slot: _Slot) -> bool:
        if not pending:
            slot.index = -1
            return False
        slot.index = pending.popleft()
        slot.obs, _ = slot.env.reset(options={"init_index": slot.index, "split": "eval"})
        slot.steps, slot.queue = 0, deque()
        slot.frames = [_frame(slot.obs, spec)] if slot.index < n_videos else None
        return True

    try:
        active = [s for s in slots if start(s)]
        while active:
            need = [s for s in active if not s.queue]
            if need:
                with torch.no_grad():
                    pred = policy.predict(obs_to_batch([s.obs for s in need], spec, [instruction_id] * len(need)),
                                          with_confidence=False)
                chunks = pred.actions.cpu().numpy()
                for s, chunk in zip(need, chunks):
                    s.queue.extend(chunk[: policy.execute_steps])
            for s in list(active):
                action = suite.action_spec().clip(s.queue.popleft())
                s.obs, _, terminated, truncated, info = s.env.step(action)
                s.steps += 1
                if s.frames is not None:
                    s.frames.append(_frame(s.obs, spec))
                done = terminated or truncated or s.steps >= max_steps
                if done:
                    records.append(
                        EpisodeRecord(task.id, s.index, init_seed(suite.name, task.id, "eval", s.index),
                                      s.steps, bool(info["is_success"]))
                    )
                    if s.frames is not None:
                        videos[s.index] = s.frames
                    bar.update(1)
                    if not start(s):
                        active.remove(s)
    finally:
        for s in slots:
            s.env.close()
    if video_dir is not None and videos:
        _write_videos(videos, task.id, video_dir, fps=min(30, int(suite.control_hz) or 20))
    return sorted(records, key=lambda r: r.init_index)


def _frame(obs: dict, spec: PolicySpec) -> np.ndarray:
    # The policy's own first camera image: no second render per step.
    return obs["images"][spec.obs.cameras[0]]


def _write_videos(videos: dict[int, list[np.ndarray]], task_id: str, out: Path, fps: int) -> None:
    import imageio.v2 as imageio

    out.mkdir(parents=True, exist_ok=True)
    for index, frames in sorted(videos.items()):
        imageio.mimwrite(out / f"{task_id}_init{index}.mp4", frames, fps=fps, macro_block_size=1)
