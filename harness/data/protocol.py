"""The data protocol: labelled / unlabelled split and batches for methods.

The unlabelled dataset is built from copies of the observations only: it has no reference to
the actions, to the labelled trajectories or to the demo file, so a method cannot reach them.
The hidden actions stay with the harness (:class:`HiddenActions`) for diagnostics only.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from harness.api.errors import UsageError
from harness.data.demos import Trajectory

Batch = dict[str, Any]


@dataclass
class SplitResult:
    """What :func:`split` returns: methods see ``labeled`` and ``unlabeled``; the harness keeps ``hidden``."""

    labeled: list[Trajectory]
    unlabeled: list[Trajectory]
    hidden: HiddenActions


class HiddenActions:
    """Actions removed from the unlabelled trajectories, for pseudo-action error diagnostics."""

    def __init__(self, actions: list[np.ndarray]) -> None:
        self._actions = actions

    def lookup(self, traj_index: np.ndarray, t: np.ndarray) -> np.ndarray:
        return np.stack([self._actions[i][j] for i, j in zip(traj_index, t)])


def split(
    trajs: list[Trajectory], *, seed: int, label_ratio: float | None = None, shots: int | None = None
) -> SplitResult:
    """Choose the labelled trajectories per task with the seed; strip actions from the rest."""
    by_task: dict[str, list[Trajectory]] = {}
    for tr in trajs:
        by_task.setdefault(tr.task_id, []).append(tr)
    labeled, unlabeled, hidden = [], [], []
    for task_id, group in by_task.items():
        group = sorted(group, key=lambda tr: tr.init_index)
        n = len(group)
        if shots is not None:
            if shots > n:
                raise UsageError(
                    f"--shots {shots} exceeds the {n} demonstrations of task {task_id}; "
                    f"raise data.demos_per_task to at least {shots}"
                )
            n_lab = shots
        else:
            n_lab = min(n, max(1, int(round(label_ratio * n))))
        # One generator per (seed, task): the choice for a task does not depend on the others.
        rng = np.random.default_rng([seed, zlib.crc32(task_id.encode())])
        order = rng.permutation(n)
        for rank, i in enumerate(order):
            tr = group[i]
            if rank < n_lab:
                labeled.append(tr)
            else:
                hidden.append(tr.actions.copy())
                unlabeled.append(replace(tr, actions=None, images=dict(tr.images)))
    return SplitResult(labeled, unlabeled, HiddenActions(hidden))


class FrameDataset:
    """All (trajectory, time) frames of a list of trajectories, as batches of torch tensors."""

    def __init__(
        self,
        trajs: list[Trajectory],
        instructions: tuple[str, ...],
        cameras: tuple[str, ...],
        action_horizon: int = 1,
        obs_window: int = 1,
    ) -> None:
        self.cameras = cameras
        self.horizon = action_horizon
        self.window = obs_window
        index = {s: i for i, s in enumerate(instructions)}
        # Per-frame arrays, concatenated once: batches are then pure fancy indexing.
        self.images = np.concatenate([np.stack([tr.images[c] for c in cameras], 1) for tr in trajs])  # N,C,H,W,3
        self.state = np.concatenate([tr.state for tr in trajs]).astype(np.float32)
        self.instruction = np.concatenate([np.full(len(tr), index[tr.instruction]) for tr in trajs])
        self.traj_index = np.concatenate([np.full(len(tr), i) for i, tr in enumerate(trajs)])
        self.t = np.concatenate([np.arange(len(tr)) for tr in trajs])
        lengths = np.array([len(tr) for tr in trajs])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self._start = starts[self.traj_index]
        self._end = (starts + lengths)[self.traj_index]  # exclusive

    def __len__(self) -> int:
        return len(self.state)

    def _offset(self, idx: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame index k steps later within the same trajectory (clamped) and whether it exists."""
        j = idx + k
        valid = j < self._end[idx]
        return np.minimum(j, self._end[idx] - 1), valid

    def _history(self, idx: np.ndarray) -> np.ndarray:
        """Frames t-W+1 .. t-1 (oldest first, the trajectory's first frame repeated before its
        start): (B, W-1, C, H, W, 3)."""
        back = [np.maximum(idx - k, self._start[idx]) for k in range(self.window - 1, 0, -1)]
        return np.stack([self.images[j] for j in back], 1)

    def batch(self, idx: np.ndarray) -> Batch:
        nxt, _ = self._offset(idx, 1)
        prev = np.maximum(idx - 1, self._start[idx])  # o_t-1 (o_t itself at a trajectory's start)
        out = {
            "images": torch.from_numpy(self.images[idx]),
            "state": torch.from_numpy(self.state[idx]),
            "instruction": torch.from_numpy(self.instruction[idx]).long(),
            "next_images": torch.from_numpy(self.images[nxt]),
            "next_state": torch.from_numpy(self.state[nxt]),
            "prev_images": torch.from_numpy(self.images[prev]),
            "prev_state": torch.from_numpy(self.state[prev]),
            "has_prev": torch.from_numpy(prev < idx),
            "traj_index": self.traj_index[idx],
            "t": self.t[idx],
            # dataset rows of o_t and o_t+1: a method with a frozen encoder caches features by them
            "frame": idx,
            "next_frame": nxt,
        }
        if self.window > 1:
            out["history"] = torch.from_numpy(self._history(idx))
        return out


class LabeledDataset(FrameDataset):
    """Frames with their action chunks ``actions`` (B, horizon, A) and ``action_mask`` (B, horizon)."""

    def __init__(self, trajs, instructions, cameras, action_horizon: int = 1, obs_window: int = 1) -> None:
        super().__init__(trajs, instructions, cameras, action_horizon, obs_window)
        self.actions = np.concatenate([tr.actions for tr in trajs]).astype(np.float32)

    def batch(self, idx: np.ndarray) -> Batch:
        out = super().batch(idx)
        chunk, mask = zip(*(self._offset(idx, k) for k in range(self.horizon)))
        out["actions"] = torch.from_numpy(np.stack([self.actions[c] for c in chunk], 1))
        out["action_mask"] = torch.from_numpy(np.stack(mask, 1))
        return out


class UnlabeledDataset(FrameDataset):
    """Frames without actions: this class has no action field, by construction."""

    def __init__(self, trajs, instructions, cameras, action_horizon: int = 1, obs_window: int = 1) -> None:
        if any(tr.actions is not None for tr in trajs):
            raise ValueError("unlabelled trajectories must have their actions removed")
        super().__init__(trajs, instructions, cameras, action_horizon, obs_window)


def random_shift(images: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """Each image shifted by up to ``pad`` pixels (edge-replicated border, as DrQ's and robomimic's
    crop randomisers): (..., H, W, 3) uint8 in, the same shape out."""
    h, w = images.shape[-3:-1]
    flat = images.reshape(-1, h, w, images.shape[-1])
    padded = np.pad(flat, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    oy, ox = rng.integers(0, 2 * pad + 1, size=(2, len(flat)))
    rows = (oy[:, None] + np.arange(h))[:, :, None]
    cols = (ox[:, None] + np.arange(w))[:, None, :]
    return padded[np.arange(len(flat))[:, None, None], rows, cols].reshape(images.shape)


class BatchSampler:
    """Uniform random frames (with replacement), from a seeded generator whose state checkpoints.

    ``shift`` > 0 shifts every observed image of a batch by up to that many pixels (at 64 px,
    scaled with the image size), drawn from the same generator, so resumes stay exact.
    """

    def __init__(self, dataset: FrameDataset, batch_size: int, seed: int, shift: int = 0) -> None:
        self.dataset, self.batch_size = dataset, batch_size
        self.rng = np.random.default_rng(seed)
        self.shift = shift

    def next(self) -> Batch:
        batch = self.dataset.batch(self.rng.integers(0, len(self.dataset), self.batch_size))
        if self.shift > 0:
            pad = max(1, round(self.shift * batch["images"].shape[-2] / 64))
            for key in ("images", "history"):
                if key in batch:
                    batch[key] = torch.from_numpy(random_shift(batch[key].numpy(), pad, self.rng))
        return batch

    def state_dict(self) -> dict:
        return self.rng.bit_generator.state

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state
