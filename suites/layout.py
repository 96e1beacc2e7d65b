"""Object placement shared by the tabletop suites (simulator-free): slots, shuffles, free spots.

Draw order is part of the reproducibility contract: shuffles first (one permutation per group),
then per object its jitter or its free-spot draws, in scene order, interleaved with whatever the
caller draws for that object right after (its yaw).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def shuffled_slots(
    objects: list[dict[str, Any]], shuffle: list[list[str]], rng: np.random.Generator, arrangements: str = "all"
) -> dict[str, np.ndarray]:
    """Each object's slot ``xy``, after the objects of each ``shuffle`` group trade places.

    ``arrangements``: "all" draws any permutation of a group; "cyclic" one of its n rotations, so a
    suite has a fixed set of n layouts (each object in each slot once), as SIMPLER's scenes have
    a fixed set of object configurations; "fixed" keeps every object in its own slot (one layout,
    varied by jitter only) and draws nothing.
    """
    if arrangements not in ARRANGEMENTS:
        raise ValueError(f"unknown arrangements {arrangements!r}; valid: {', '.join(ARRANGEMENTS)}")
    slots = {o["name"]: np.array(o["xy"], np.float64) for o in objects}
    for group in shuffle if arrangements != "fixed" else []:
        n = len(group)
        perm = rng.permutation(n) if arrangements == "all" else np.roll(np.arange(n), int(rng.integers(n)))
        base = [slots[name].copy() for name in group]
        for name, j in zip(group, perm):
            slots[name] = base[j]
    return slots


ARRANGEMENTS = ("all", "cyclic", "fixed")


def place(
    name: str,
    slots: dict[str, np.ndarray],
    rng: np.random.Generator,
    jitter: float,
    region: tuple[list[float], list[float]],
    taken: list[np.ndarray],
    gap: float,
) -> np.ndarray:
    """The xy of one object: its slot plus jitter, or (an object without a slot, a distractor) a
    spot in ``region`` at least ``gap`` from everything in ``taken``. Appends it to ``taken``."""
    if name in slots:
        xy = slots[name] + rng.uniform(-jitter, jitter, size=2)
    else:
        for _ in range(100):
            xy = rng.uniform(*region)
            if all(np.linalg.norm(xy - p) > gap for p in taken):
                break
    taken.append(xy)
    return xy


# The gripper pointing straight down (half a turn about x), the pose every tabletop expert holds.
_DOWN_QUAT_XYZW = (1.0, 0.0, 0.0, 0.0)


def gripper_orientation(quat_xyzw) -> np.ndarray:
    """The end effector's orientation as a rotation vector relative to the downward gripper.

    A rotation vector of the absolute orientation sits near angle pi for a downward gripper, where
    it jumps between (pi - e) n and -(pi - e) n for nearly equal poses (demonstrations flipped sign
    up to 3 times each); relative to the downward pose it is small and continuous.
    """
    from scipy.spatial.transform import Rotation

    return (Rotation.from_quat(_DOWN_QUAT_XYZW).inv() * Rotation.from_quat(quat_xyzw)).as_rotvec()
