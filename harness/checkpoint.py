"""Training checkpoints: ``last.pt`` written atomically, the previous one kept as ``last_bak.pt``."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch


def save(state: dict[str, Any], directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    last, bak = directory / "last.pt", directory / "last_bak.pt"
    tmp = directory / f"last.pt.tmp{os.getpid()}"
    torch.save(state, tmp)
    if last.exists():
        os.replace(last, bak)
    os.replace(tmp, last)
    return last


def load(directory: Path) -> dict[str, Any] | None:
    """The newest readable checkpoint in ``directory`` (falls back to the backup), or None."""
    for name in ("last.pt", "last_bak.pt"):
        path = directory / name
        if path.exists():
            try:
                return torch.load(path, map_location="cpu", weights_only=False)
            except Exception:  # a checkpoint cut short by a kill: try the older one
                continue
    return None
