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


def fast_offscreen(sim, image_size: int, multisamples: int | None = None) -> None:
    """Render settings for small views from a robosuite ``MjSim``: reflections off (they double
    the vertex work of a render; the Panda alone has ~168k faces), a 512 shadow map and the
    offscreen buffer sized to the image (robosuite's defaults are sized for 640 px views);
    ``multisamples`` sets the buffer's anti-aliasing samples (MuJoCo's default 4; None keeps it)."""
    import mujoco

    sim.model._model.vis.quality.shadowsize = 512
    if multisamples is not None:  # read when the buffer is made, just below
        sim.model._model.vis.quality.offsamples = multisamples
    ctx = sim._render_context_offscreen
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    ctx.update_offscreen_size(image_size, image_size)


def set_offscreen_samples(sim, samples: int) -> None:
    """Set the anti-aliasing samples of a robosuite ``MjSim``'s offscreen buffer (0: none) and
    rebuild the buffer: MuJoCo reads the samples only when it makes one."""
    sim.model._model.vis.quality.offsamples = samples
    ctx = sim._render_context_offscreen
    ctx.gl_ctx.make_current()
    ctx.con.free()
    ctx._set_mujoco_context_and_buffers()


def check_visual_max_faces(max_faces: int) -> None:
    """The one-line error for a bad ``suite.visual_max_faces`` (suites.render_lod's face budget)."""
    if max_faces < 0:
        from harness.api.errors import UsageError

        raise UsageError(f"suite.visual_max_faces {max_faces} must be >= 0 (0: full meshes)")


def check_pictures(pictures: bool) -> None:
    """The one-line refusal of ``suite.pictures=false`` in a run: envs without a renderer are for
    checks of the physics, the experts and the success predicates; a run's demos, policy and
    evaluation all see the pictures."""
    if not pictures:
        from harness.api.errors import UsageError

        raise UsageError("suite.pictures false is for physics and success checks; a run needs pictures (true)")


def make_current(sim) -> None:
    """Make a robosuite ``MjSim``'s GL context current before it renders or frees buffers: robosuite
    renders into whichever context is current, and with several envs in one process (an eval
    group, dm_control beside it) that is another env's unless made current here."""
    sim._render_context_offscreen.gl_ctx.make_current()
