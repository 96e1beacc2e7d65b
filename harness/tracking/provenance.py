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


def machine(device: str = "cpu") -> dict[str, str]:
    """What computed a run: the CPU model, its cores, torch's threads and the training device. Seeds
    reproduce a run on one machine, not across CPUs (docs/headroom.md measured a cell moving 9 points), so
    a report says which machines its rows came from."""
    import os
    import platform

    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    dev = str(device)
    if dev.startswith("cuda") and torch.cuda.is_available():
        dev = f"{dev} ({torch.cuda.get_device_name(torch.device(dev))})"
    from harness.kernels import settings

    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "torch_threads": str(torch.get_num_threads()),
        "device": dev,
        **settings(),  # the kernels torch dispatched to, and the variables that chose them
    }
