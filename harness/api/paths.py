"""The one data directory that holds all state: demo cache, checkpoints, the MLflow store."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from harness.api.errors import HarnessError


def data_dir() -> Path:
    """``$HARNESS_HOME`` or ``~/.local/share/vla-harness``; created and checked writable."""
    root = Path(os.environ.get("HARNESS_HOME") or Path.home() / ".local" / "share" / "vla-harness")
    root = root.expanduser().resolve()
    try:
        root.mkdir(parents=True, exist_ok=True)
        # A probe of this process's own (a fixed name raced: two cells starting together removed
        # each other's probe and one of them reported the directory unwritable).
        with tempfile.NamedTemporaryFile(dir=root, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise HarnessError(
            f"data directory {root} is not writable ({exc.strerror}); set HARNESS_HOME to a writable folder"
        ) from None
    return root


def sub(name: str) -> Path:
    path = data_dir() / name
    path.mkdir(parents=True, exist_ok=True)
    return path
