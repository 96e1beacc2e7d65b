"""Closed-loop evaluation: every task on its fixed evaluation initial states.

Episodes of all tasks are stepped in lockstep across envs (in subprocesses when ``workers > 0``)
so the policy runs batched; each episode's initial state comes from its own index only, so
results do not depend on ``parallel_envs`` or ``workers``.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from harness.api.backbone import Backbone
from harness.api.specs import PolicySpec, Task
from harness.api.suite import Suite, init_seed
from harness.device import model_device, to_device
from harness.evaluation.execution import executor_for
from harness.progress import progress


@dataclass
class EpisodeRecord:
    """One evaluation episode."""

    task: str
    init_index: int
    seed: int
    steps: int
    success: bool
    completed: int = 0  # sub-tasks done in order (chains and multi-goal tasks; 0 elsewhere)

    def to_dict(self) -> dict:
        return asdict(self)


def evaluate(
    policy: Backbone,
    suite: Suite,
    tasks: list[Task],
    spec: PolicySpec,
    *,
    episodes_per_task: int,
    parallel_envs: int,
    image_size: int,
    workers: int = 0,
    variant: str | None = None,
    max_episode_steps: int | None = None,
    videos_per_task: int = 0,
    video_dir: Path | None = None,
    split: str = "eval",
    first_index: int = 0,
    timing: dict[str, float] | None = None,
) -> list[EpisodeRecord]:
    """Run ``episodes_per_task`` episodes per task (initial states ``first_index`` .. + n-1 of
    ``split``: "eval", or "val" for the disjoint validation states); return the records.

    ``parallel_envs`` episodes run at once (the policy's batch), in ``workers`` subprocesses
    (0: in this process). Results depend on neither: each episode's initial state comes from its
    own index, and the policy is deterministic given its observation.

    ``timing``, when given, gains ``policy_s``: the seconds spent in the policy's predictions.
    """
    from harness.evaluation.vector import SlotVector

    policy.eval()
    device = model_device(policy)  # the policy acts where it trained; the simulators stay on the CPU
    queue = deque((t, i) for t in tasks for i in range(first_index, first_index + episodes_per_task))
    instruction_id = {s: i for i, s in enumerate(spec.instructions)}
    limits = {t.id: max_episode_steps or t.max_episode_steps for t in tasks}
    window = policy.obs_window
    cam = spec.obs.cameras[0]  # videos show the policy's own first camera: no extra render
    running: dict[int, dict] = {}  # slot -> its episode
    records: list[EpisodeRecord] = []
    videos: dict[str, dict[int, list[np.ndarray]]] = {}

    def assign(slots) -> dict:
        out = {}
        for slot in slots:
            if queue:
                task, index = queue.popleft()
                running[slot] = {
                    "task": task,
                    "index": index,
                    "steps": 0,
                    "completed": 0,
                    "executor": executor_for(policy),
                    "window": deque(maxlen=max(window - 1, 1)),  # earlier frames only
                    "frames": [] if index - first_index < videos_per_task else None,
                }
                out[slot] = (task.id, index, split)
            else:
                running.pop(slot, None)
                out[slot] = None
        return out

    def start(vec, slots) -> dict:
        started = assign(slots)
        obs = vec.start(started)
        for slot, episode in started.items():
            if episode is not None:
                if window > 1:  # before the start: the first frame
                    running[slot]["window"].extend([observed(obs, slot)] * (window - 1))
                if running[slot]["frames"] is not None:
                    running[slot]["frames"].append(obs["images"][cam][slot].copy())
        return obs

    def observed(obs, slot) -> np.ndarray:
        return np.stack([obs["images"][c][slot] for c in spec.obs.cameras])

    total = len(queue)
    policy_s = 0.0
    vec = SlotVector(suite, image_size, min(parallel_envs, total), workers, variant=variant)
    try:
        with progress(total=total, desc="eval") as bar:
            obs = start(vec, range(vec.n))
            while running:
                need = [s for s, ep in running.items() if ep["executor"].needs_prediction()]
                if need:
                    batch = {
                        "images": torch.from_numpy(np.stack([observed(obs, s) for s in need])),
                        "state": torch.from_numpy(obs["state"][need].astype(np.float32)),
                        "instruction": torch.tensor(
                            [instruction_id[running[s]["task"].instruction_at(running[s]["completed"])] for s in need]
                        ),
                    }
                    if window > 1:
                        batch["history"] = torch.from_numpy(np.stack([np.stack(running[s]["window"]) for s in need]))
                    t_policy = time.perf_counter()
                    # inference_mode, not no_grad: nothing here is ever differentiated, and it skips
                    # autograd's bookkeeping (1.04-1.08x per prediction, bench_backbones --levers)
                    with torch.inference_mode():
                        chunks = (
                            policy.predict(to_device(batch, device), with_confidence=False)
                            .actions.float()
                            .cpu()
                            .numpy()
                        )
                    policy_s += time.perf_counter() - t_policy
                    for s, chunk in zip(need, chunks):
                        running[s]["executor"].push(chunk)
                actions = np.zeros((vec.n, spec.action.dim), np.float32)
                for s, ep in running.items():
                    actions[s] = spec.action.clip(ep["executor"].next_action())
                    if window > 1:
                        ep["window"].append(observed(obs, s))  # this frame is history after the step
                obs, success, slot_done, completed = vec.step(actions)
                finished = []
                for s, ep in running.items():
                    ep["steps"] += 1
                    if completed[s] != ep["completed"]:
                        ep["completed"] = int(completed[s])
                        if ep["task"].subtasks:  # a new instruction: drop the rest of a chunk planned for the last one
                            ep["executor"] = executor_for(policy)
                    if ep["frames"] is not None:
                        ep["frames"].append(obs["images"][cam][s].copy())
                    if slot_done[s] or ep["steps"] >= limits[ep["task"].id]:
                        task = ep["task"]
                        seed = init_seed(suite.name, task.id, split, ep["index"])
                        records.append(
                            EpisodeRecord(task.id, ep["index"], seed, ep["steps"], bool(success[s]), ep["completed"])
                        )
                        if ep["frames"] is not None:
                            videos.setdefault(task.id, {})[ep["index"]] = ep["frames"]
                        bar.update(1)
                        finished.append(s)
                if finished:
                    obs = start(vec, finished)
    finally:
        vec.close()
        if timing is not None:
            timing["policy_s"] = timing.get("policy_s", 0.0) + policy_s
    if video_dir is not None:
        for task_id, vids in videos.items():
            _write_videos(vids, task_id, video_dir, fps=min(30, int(suite.control_hz) or 20))
    order = {t.id: k for k, t in enumerate(tasks)}
    return sorted(records, key=lambda r: (order[r.task], r.init_index))


def _write_videos(videos: dict[int, list[np.ndarray]], task_id: str, out: Path, fps: int) -> None:
    import imageio.v2 as imageio

    out.mkdir(parents=True, exist_ok=True)
    for index, frames in sorted(videos.items()):
        imageio.mimwrite(out / f"{task_id}_init{index}.mp4", frames, fps=fps, macro_block_size=1)
