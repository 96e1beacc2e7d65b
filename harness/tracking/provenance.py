"""Where a result came from: git commit and the versions of the libraries that shape numbers."""

from __future__ import annotations

import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

VERSIONED = ("torch", "numpy", "mujoco", "dm-control", "robosuite", "mani-skill", "sapien", "gymnasium", "mlflow")


def package_versions() -> dict[str, str]:
    out = {}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not-installed"
    return out


def git_commit() -> tuple[str, bool]:
    """(commit, dirty) of the harness source tree; ("unknown", False) outside a git checkout."""
    root = Path(__file__).resolve().parents[2]  # harness/tracking/provenance.py -> the checkout
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        if commit.returncode != 0:
            return "unknown", False
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
        return commit.stdout.strip(), bool(status.stdout.strip())
    except (OSError, subprocess.TimeoutExpired):
        return "unknown", False
