"""Training checkpoints: ``last.pt`` written atomically, the previous one kept as ``last_bak.pt``.

A checkpoint holds tensors and plain data only (dicts, lists, numbers, strings) and is read with
``torch.load(weights_only=True)``: a data directory is something people copy and share, and a
crafted file must fail to load, never run code. Reading reports which file it used and why it
skipped another; with files present but none readable it is an error, not a silent restart.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from harness.api.errors import HarnessError
from harness.api.files import write_atomically

NAMES = ("last.pt", "last_bak.pt")


class CheckpointError(HarnessError):
    """Checkpoints exist for a run but none of them can be read back."""


def save(state: dict[str, Any], directory: Path) -> Path:
    """Write ``state`` as ``last.pt`` (the previous one kept as ``last_bak.pt``), flushed to the disk
    before it replaces anything: a kill or a full disk mid-write leaves both earlier files as they were."""
    last, bak = (directory / n for n in NAMES)

    def keep_previous() -> None:
        if last.exists():
            os.replace(last, bak)

    return write_atomically(last, lambda tmp: torch.save(state, tmp), before_replace=keep_previous)


def _reason(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:160]}" if text else type(exc).__name__


def load(directory: Path, log: Callable[[str], None] = print) -> dict[str, Any] | None:
    """The newest readable checkpoint in ``directory`` (falling back to the backup, and saying so);
    None when there is none at all. Raises :class:`CheckpointError` when files exist and none loads."""
    skipped = []
    for path in (directory / n for n in NAMES):
        if not path.exists():
            continue
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            if not isinstance(state, dict) or "step" not in state:
                raise ValueError("not a harness training checkpoint")
        except Exception as exc:  # cut short by a kill, damaged, or not plain data (a pickle with code)
            skipped.append(f"{path} ({_reason(exc)})")
            log(f"resume: skipping {path}: {_reason(exc)}")
            continue
        log(f"resume: using {path} (step {state['step']})")
        return state
    if skipped:
        raise CheckpointError(
            f"no usable checkpoint to resume from: {'; '.join(skipped)}; "
            f"delete {directory} to restart this cell from step 0"
        )
    return None
