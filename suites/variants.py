"""Robustness variants of the evaluation distribution (the training data never sees them).

``unseen-task`` holds tasks out of training; the others perturb each evaluation episode, drawn
from that episode's own initial-state seed so a variant's episodes are as reproducible as the
plain ones: ``lighting`` (light intensity and tint), ``object`` (shade and, where the success
check allows, size of the task objects), ``distractor`` (extra objects that play no part in the
task), ``camera`` (a small shift and turn of the policy's cameras). The MuJoCo helpers here act
on a compiled ``mujoco.MjModel`` and restore its original values before each new draw.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

VARIANTS = ("unseen-task", "lighting", "object", "distractor", "camera")
PERTURBATIONS = ("lighting", "object", "distractor", "camera")


def variant_rng(seed: int, variant: str) -> np.random.Generator:
    """The perturbation's own stream: independent of the initial state's draws, fixed by its seed."""
    return np.random.default_rng([seed, sum(map(ord, variant))])


def _small_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(-max_deg, max_deg))
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])  # wxyz


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


class MujocoVariant:
    """Applies one perturbation variant to a MuJoCo model, episode by episode.

    ``object_geoms``: geoms whose shade may change; ``resizable_geoms``: those whose size may
    change too (never a geom that defines success, such as a target); ``cameras``: camera ids.
    """

    def __init__(
        self,
        model,
        variant: str,
        *,
        object_geoms: Iterable[int] = (),
        resizable_geoms: Iterable[int] = (),
        cameras: Iterable[int] = (),
        distractor_geoms: Iterable[int] = (),
        distractor_region: tuple[tuple[float, float], ...] = ((-0.2, 0.2), (-0.2, 0.2), (0.02, 0.02)),
    ) -> None:
        if variant not in PERTURBATIONS:
            raise ValueError(f"unknown perturbation {variant!r}; valid: {', '.join(PERTURBATIONS)}")
        self.model, self.variant = model, variant
        self.object_geoms, self.resizable = list(object_geoms), list(resizable_geoms)
        self.cameras, self.distractors, self.region = list(cameras), list(distractor_geoms), distractor_region
        m = model
        self._orig = {
            "light_diffuse": m.light_diffuse.copy(),
            "light_ambient": m.light_ambient.copy(),
            "head_diffuse": np.array(m.vis.headlight.diffuse),
            "head_ambient": np.array(m.vis.headlight.ambient),
            "geom_rgba": m.geom_rgba.copy(),
            "mat_rgba": m.mat_rgba.copy(),
            "geom_size": m.geom_size.copy(),
            "geom_rbound": m.geom_rbound.copy(),
            "cam_pos": m.cam_pos.copy(),
            "cam_quat": m.cam_quat.copy(),
            "geom_pos": m.geom_pos.copy(),
        }

    def restore(self) -> None:
        m, o = self.model, self._orig
        m.light_diffuse[:], m.light_ambient[:] = o["light_diffuse"], o["light_ambient"]
        m.vis.headlight.diffuse[:], m.vis.headlight.ambient[:] = o["head_diffuse"], o["head_ambient"]
        m.geom_rgba[:], m.mat_rgba[:], m.geom_size[:], m.geom_rbound[:] = (
            o["geom_rgba"],
            o["mat_rgba"],
            o["geom_size"],
            o["geom_rbound"],
        )
        m.cam_pos[:], m.cam_quat[:], m.geom_pos[:] = o["cam_pos"], o["cam_quat"], o["geom_pos"]

    def apply(self, rng: np.random.Generator) -> dict[str, float]:
        """Draw and apply this episode's perturbation; returns what was drawn (for the record)."""
        self.restore()
        m = self.model
        if self.variant == "lighting":
            scale, tint = rng.uniform(0.35, 1.7), rng.uniform(0.75, 1.25, 3)
            m.light_diffuse[:] = np.clip(self._orig["light_diffuse"] * scale * tint, 0, 1)
            m.light_ambient[:] = np.clip(self._orig["light_ambient"] * scale * tint, 0, 1)
            m.vis.headlight.diffuse[:] = np.clip(self._orig["head_diffuse"] * scale * tint, 0, 1)
            m.vis.headlight.ambient[:] = np.clip(self._orig["head_ambient"] * scale * tint, 0, 1)
            return {"light_scale": float(scale)}
        if self.variant == "object":
            for g in self.object_geoms:
                shade = rng.uniform(0.6, 1.4)
                m.geom_rgba[g, :3] = np.clip(self._orig["geom_rgba"][g, :3] * shade, 0, 1)
                mat = m.geom_matid[g]
                if mat >= 0:  # a material's colour wins over the geom's
                    m.mat_rgba[mat, :3] = np.clip(self._orig["mat_rgba"][mat, :3] * shade, 0, 1)
            for g in self.resizable:
                s = rng.uniform(0.85, 1.15)
                m.geom_size[g] = self._orig["geom_size"][g] * s
                m.geom_rbound[g] = self._orig["geom_rbound"][g] * s
            return {}
        if self.variant == "distractor":
            for g in self.distractors:
                m.geom_pos[g] = [rng.uniform(lo, hi) for lo, hi in self.region]
                m.geom_rgba[g] = [*rng.uniform(0.1, 0.95, 3), 1.0]
            return {}
        # camera
        for c in self.cameras:
            pos = self._orig["cam_pos"][c]
            shift = rng.normal(size=3)
            m.cam_pos[c] = pos + 0.04 * np.linalg.norm(pos) * shift / np.linalg.norm(shift)
            m.cam_quat[c] = _quat_mul(_small_rotation(rng, 3.0), self._orig["cam_quat"][c])
        return {}


def distractor_xml(n: int, size: float, names: str = "distractor") -> str:
    """Visual-only spheres to add to a MJCF worldbody (they collide with nothing)."""
    return "".join(
        f'<geom name="{names}_{i}" type="sphere" size="{size}" rgba="0.9 0.6 0.1 1" contype="0" conaffinity="0" '
        f'group="0" pos="0 0 -10"/>'
        for i in range(n)
    )
