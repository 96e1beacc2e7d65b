"""How a policy's predicted action chunks become one action per control step.

- :class:`ChunkQueue`: execute the first ``execute_steps`` actions of each chunk, then replan
  (open loop when that is the whole chunk: OpenVLA-OFT, pi0's replanning).
- :class:`TemporalEnsemble`: predict every step and average the actions all live chunks predicted
  for this step with weights exp(-m * i), i = 0 for the oldest (ACT's temporal ensembling, which
  Octo's evaluation also uses).
"""

from __future__ import annotations

from collections import deque

import numpy as np


class ChunkQueue:
    """Executes ``execute`` actions of each chunk before asking for the next one."""

    def __init__(self, execute: int) -> None:
        self.execute = execute
        self.queue: deque[np.ndarray] = deque()

    def needs_prediction(self) -> bool:
        return not self.queue

    def push(self, chunk: np.ndarray) -> None:
        self.queue.extend(chunk[: self.execute])

    def next_action(self) -> np.ndarray:
        return self.queue.popleft()


class TemporalEnsemble:
    """Averages, for the current step, every live chunk's prediction (weights exp(-m i))."""

    def __init__(self, decay: float) -> None:
        if decay < 0:
            raise ValueError(f"temporal ensemble decay {decay} must be >= 0")
        self.decay = decay
        self.t = 0
        self.chunks: deque[tuple[int, np.ndarray]] = deque()  # (step it was predicted at, chunk)

    def needs_prediction(self) -> bool:
        return True

    def push(self, chunk: np.ndarray) -> None:
        self.chunks.append((self.t, np.asarray(chunk)))

    def next_action(self) -> np.ndarray:
        while self.chunks and self.t - self.chunks[0][0] >= len(self.chunks[0][1]):
            self.chunks.popleft()  # it has no prediction for this step any more
        preds = np.stack([c[self.t - start] for start, c in self.chunks])  # oldest first
        w = np.exp(-self.decay * np.arange(len(preds)))
        self.t += 1
        return (w[:, None] * preds).sum(0) / w.sum()


def executor_for(policy) -> ChunkQueue | TemporalEnsemble:
    """The action scheduler a backbone asks for (its ``temporal_ensemble`` / ``execute_steps``)."""
    decay = getattr(policy, "temporal_ensemble", None)
    return ChunkQueue(policy.execute_steps) if decay is None else TemporalEnsemble(decay)
