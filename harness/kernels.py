"""Which CPU kernels torch runs, and a setting that makes them the same on every x86-64 machine.

torch picks its vectorised kernels (ATen's ``DEFAULT`` / ``AVX2`` / ``AVX512``), oneDNN its
convolution code and MKL its GEMM code path from the CPU it finds, so one cell key and seed gave
61.3% on one machine and 52.5% on another (the loss already differed at step 25). With
``train.cpu_kernels=portable`` the harness fixes each choice before torch loads: ATen's portable
kernels, oneDNN capped at SSE4.1, MKL's conditional numerical reproducibility (``MKL_CBWR``) in its
``COMPATIBLE`` mode (every cell already runs torch's deterministic algorithms). The guarantee: the same numbers on x86-64
machines with this setting and the same ``train.threads`` (the thread count splits reductions); not
across CPU architectures (ARM), torch or MKL versions, or on a GPU. The cost is speed (docs/usage.md).

The variables must be in the environment when torch is first imported, and the CLI has imported
torch by the time the config is resolved, so a ``portable`` command re-executes itself once with them.
"""

from __future__ import annotations

import os
import sys

KERNELS = ("native", "portable")
# What each variable fixes: ATen's dispatch, oneDNN's instruction set, MKL's code path.
PORTABLE_ENV = {
    "ATEN_CPU_CAPABILITY": "default",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
    "DNNL_MAX_CPU_ISA": "SSE41",  # oneDNN's older name for the same cap
    "MKL_CBWR": "COMPATIBLE",
}
MARK = "HARNESS_CPU_KERNELS"  # set in the re-executed process: it never re-executes again


def portable_active() -> bool:
    """Whether this process started with every portable setting in its environment."""
    return all(os.environ.get(k) == v for k, v in PORTABLE_ENV.items())


def ensure(kernels: str, argv: list[str]) -> None:
    """Make this process run ``kernels``: for ``portable``, re-execute the harness command ``argv``
    with the portable environment unless it already has it (returns only when it has)."""
    if kernels != "portable" or portable_active():
        return
    if os.environ.get(MARK) == "portable":  # re-executed and still not portable: something reset it
        from harness.api.errors import HarnessError

        raise HarnessError(f"train.cpu_kernels=portable: the environment lost {', '.join(PORTABLE_ENV)}")
    env = {**os.environ, **PORTABLE_ENV, MARK: "portable"}
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, "-m", "harness.cli", *argv], env)


def settings() -> dict[str, str]:
    """What this process's kernels are, for the run's tags: ATen's capability, the BLAS torch was
    built with, and each variable that steers a choice (``native`` where unset)."""
    import torch

    blas = next(
        (p.split("=", 1)[1] for p in torch.__config__.show().replace(",", " ").split() if p.startswith("BLAS_INFO=")),
        "unknown",
    )
    out = {"cpu_capability": torch.backends.cpu.get_cpu_capability(), "blas": blas}
    for key in ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_CBWR"):
        out[key.lower()] = os.environ.get(key, "native")
    out["cpu_kernels"] = "portable" if portable_active() else "native"
    return out


__all__ = ["KERNELS", "PORTABLE_ENV", "ensure", "portable_active", "settings"]
