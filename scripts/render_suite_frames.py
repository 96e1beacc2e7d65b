"""Save one frame of every suite into docs/suites/ (what a policy sees, cameras side by side).

Run: MUJOCO_GL=egl .venv/bin/python scripts/render_suite_frames.py [size]
"""

from __future__ import annotations

import sys
from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from harness.api.registry import SUITES, load_plugins

OUT = Path(__file__).resolve().parent.parent / "docs" / "suites"


def frame(suite, size: int) -> np.ndarray:
    """The first task's evaluation state 0 after a third of its expert demonstration."""
    task = suite.tasks()[0]
    env = suite.make_env(task, size)
    try:
        obs, _ = env.reset(options={"init_index": 0, "split": "eval"})
        expert = suite.expert(task)
        expert.reset(env)
        for _ in range(task.max_episode_steps // 4):
            obs, _, term, trunc, _ = env.step(expert.act(env, obs))
            if term or trunc:
                break
        return np.concatenate([obs["images"][c] for c in suite.obs_spec(size).cameras], axis=1)
    finally:
        env.close()


def mosaic(frames: dict[str, np.ndarray], size: int, per_row: int = 5) -> np.ndarray:
    """The first camera of each suite, labelled, in rows (docs/suites.png, shown in docs/suites.md)."""
    from PIL import Image, ImageDraw

    tiles = []
    for name, img in frames.items():
        canvas = Image.new("RGB", (size, size + 18), "white")
        canvas.paste(Image.fromarray(img[:, :size]), (0, 18))
        ImageDraw.Draw(canvas).text((3, 3), name, fill="black")
        tiles.append(np.array(canvas))
    while len(tiles) % per_row:
        tiles.append(np.full_like(tiles[0], 255))
    return np.concatenate([np.concatenate(tiles[i : i + per_row], 1) for i in range(0, len(tiles), per_row)], 0)


if __name__ == "__main__":
    load_plugins()
    size = int(sys.argv[1]) if len(sys.argv) > 1 else 128
    OUT.mkdir(parents=True, exist_ok=True)
    frames = {}
    for entry in SUITES:
        frames[entry.name] = img = frame(entry.cls(), size)
        imageio.imwrite(OUT / f"{entry.name}.png", img)
        print(OUT / f"{entry.name}.png", img.shape)
    shown = {n: f for n, f in frames.items() if n != "dmc-reacher-hard"}  # looks like dmc-reacher
    order = sorted(shown, key=lambda n: ("libero simpler dmc".split().index(n.split("-")[0]), n))
    imageio.imwrite(OUT.parent / "suites.png", mosaic({n: shown[n] for n in order}, size))
