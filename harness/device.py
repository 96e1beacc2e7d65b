"""Where a cell computes: device and precision from the config, and moving batches there.

``train.device``: ``auto`` (CUDA when torch sees a GPU, else the CPU), ``cpu``, ``cuda`` or
``cuda:N``. ``train.precision``: ``auto`` (bf16 autocast on a CUDA device that supports it, fp32
elsewhere), ``fp32`` or ``bf16``. The simulators always run on the CPU, in their worker processes;
only the policy and the training move. Random draws of the methods come from their CPU generator
and are moved to the device, so views and samples are the same on any device; CUDA kernels
themselves are not bit-deterministic (see docs/usage.md).
"""

from __future__ import annotations

import re
from contextlib import nullcontext
from typing import Any

DEVICES = ("auto", "cpu", "cuda", "cuda:N")
PRECISIONS = ("auto", "fp32", "bf16")


def check_device(name: str) -> None:
    """One-line errors for a device name that is not one, or names a GPU torch does not see."""
    from harness.api.errors import UsageError

    if name not in ("auto", "cpu", "cuda") and not re.fullmatch(r"cuda:\d+", name):
        raise UsageError(f"unknown train.device {name!r}; valid: {', '.join(DEVICES)}")
    if name.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            build = "a CPU build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
            raise UsageError(
                f"train.device {name}: torch {torch.__version__} ({build}) sees no CUDA device; "
                f"use --device cpu, or install the CUDA build of torch (bash scripts/setup.sh --cuda)"
            )
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise UsageError(f"train.device {name}: only {torch.cuda.device_count()} CUDA device(s) visible")


def resolve_device(name: str):
    """The ``torch.device`` a config's ``train.device`` means on this machine."""
    import torch

    check_device(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def resolve_precision(name: str, device) -> str:
    """``fp32`` or ``bf16`` for ``train.precision`` on ``device``."""
    from harness.api.errors import UsageError

    if name not in PRECISIONS:
        raise UsageError(f"unknown train.precision {name!r}; valid: {', '.join(PRECISIONS)}")
    if name != "auto":
        return name
    if device.type == "cuda":
        import torch

        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "fp32"


def autocast(device, precision: str):
    """The autocast context of ``precision`` on ``device`` (nothing for fp32)."""
    if precision != "bf16":
        return nullcontext()
    import torch

    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def to_device(batch: dict[str, Any], device) -> dict[str, Any]:
    """A batch with its tensors on ``device`` (other entries, e.g. numpy frame indices, as they are)."""
    if device.type == "cpu":
        return batch
    return {
        k: v.to(device, non_blocking=True) if hasattr(v, "to") and hasattr(v, "device") else v for k, v in batch.items()
    }


def model_device(module):
    """The device of a module's first parameter (the CPU for one without parameters, or for a
    policy that is not a torch module, such as a benchmark's constant policy)."""
    import torch

    params = getattr(module, "parameters", None)
    p = next(params(), None) if callable(params) else None
    return p.device if p is not None else torch.device("cpu")
