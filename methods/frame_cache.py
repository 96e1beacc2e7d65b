"""Features of dataset frames under a frozen encoder, computed once per frame and reused.

A method whose encoder never changes (SemiVLA's h(.) after warm-up) sees the same frames many
times: a uniform sampler draws every frame of a small demonstration set within a few hundred steps.
Batches from the harness's datasets carry each frame's dataset row (``frame``, ``next_frame``), so
the features can be keyed by row. Batches without rows (hand-made ones, probes) are not cached.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch


class FrameCache:
    """Per-row feature tables, one per named dataset (rows of two datasets are different frames).

    ``lookup`` returns the features of the given rows, encoding the rows it has not seen in a
    single call of ``encode``. The tables are plain tensors, so a checkpoint can carry them and a
    resumed run reads exactly the values an uninterrupted one would.
    """

    def __init__(self) -> None:
        self.values: dict[str, torch.Tensor] = {}
        self.filled: dict[str, torch.Tensor] = {}

    def __len__(self) -> int:
        return sum(int(f.sum()) for f in self.filled.values())

    def _known(self, name: str, rows: torch.Tensor) -> torch.Tensor:
        filled = self.filled.get(name)
        known = torch.zeros(len(rows), dtype=torch.bool, device=rows.device)
        if filled is not None:
            inside = rows < len(filled)
            known[inside] = filled[rows[inside]]
        return known

    def _store(self, name: str, rows: torch.Tensor, feats: torch.Tensor) -> None:
        vals, filled = self.values.get(name), self.filled.get(name)
        size = int(rows.max()) + 1
        if vals is None or len(vals) < size:
            cap = max(size, 2 * (0 if vals is None else len(vals)))  # doubling: few regrowths
            new_vals = feats.new_zeros(cap, feats.shape[-1])
            new_filled = torch.zeros(cap, dtype=torch.bool, device=feats.device)
            if vals is not None:
                new_vals[: len(vals)], new_filled[: len(filled)] = vals, filled
            vals, filled = self.values[name], self.filled[name] = new_vals, new_filled
        vals[rows] = feats
        filled[rows] = True

    def lookup(
        self, parts: Sequence[tuple[str, np.ndarray, torch.Tensor]], encode: Callable[[torch.Tensor], torch.Tensor]
    ) -> list[torch.Tensor]:
        """Features of every ``(dataset name, rows, images)`` part, in order."""
        rows = [torch.as_tensor(np.asarray(r), dtype=torch.long, device=imgs.device) for _, r, imgs in parts]
        misses = [~self._known(name, r) for (name, _, _), r in zip(parts, rows)]
        if any(bool(m.any()) for m in misses):
            feats = encode(torch.cat([imgs[m] for (_, _, imgs), m in zip(parts, misses)]))
            counts = [int(m.sum()) for m in misses]
            for (name, _, _), r, m, f in zip(parts, rows, misses, feats.split(counts)):
                if len(f):
                    self._store(name, r[m], f)
        return [self.values[name][r] for (name, _, _), r in zip(parts, rows)]

    def state_dict(self) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """The filled rows of each table, with their values."""
        out = {}
        for name, filled in self.filled.items():
            rows = filled.nonzero().squeeze(1)
            out[name] = (rows.cpu(), self.values[name][rows].cpu())
        return out

    def load_state_dict(self, state: dict[str, tuple[torch.Tensor, torch.Tensor]], device=None) -> None:
        self.values, self.filled = {}, {}
        for name, (rows, vals) in state.items():
            if len(rows):
                self._store(name, rows.to(device), vals.to(device))
