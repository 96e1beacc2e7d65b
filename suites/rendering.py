"""Rendering set-up shared by the MuJoCo-based suites (dm-control, robosuite)."""

from __future__ import annotations

import os


def ensure_mujoco_gl() -> None:
    """Headless MuJoCo rendering: EGL (Mesa llvmpipe) unless the user chose a backend."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    elif os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
