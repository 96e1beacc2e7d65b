"""The render twin (suites/render_lod.py): coarser visual meshes in the pictures, the full model in
the physics. A small textured scene stands in for LIBERO's (which needs the real suites installed)."""

from __future__ import annotations

import numpy as np
import pytest

from suites import render_lod
from suites.rendering import ensure_mujoco_gl


def _sphere_soup(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere as a triangle soup (every face its own three vertices, as MuJoCo loads OBJ and STL)."""
    t = (1 + 5**0.5) / 2
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t)]
    verts += [(0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2)]
    faces += [(10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5)]
    faces += [(2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    v = np.array(verts, float)
    tris = v[np.array(faces)]
    for _ in range(subdivisions):
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tris = np.concatenate([np.stack(f, 1) for f in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    tris = tris / np.linalg.norm(tris, axis=2, keepdims=True)
    return tris.reshape(-1, 3), np.arange(len(tris) * 3).reshape(-1, 3)


def _uv(points: np.ndarray) -> np.ndarray:
    """Latitude-longitude texture coordinates (what the test's texture is mapped with)."""
    u = 0.5 + np.arctan2(points[:, 1], points[:, 0]) / (2 * np.pi)
    v = 0.5 + np.arcsin(np.clip(points[:, 2], -1, 1)) / np.pi
    return np.stack([u, v], 1)


def _area(verts: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def test_decimate_welds_a_triangle_soup_keeps_its_surface_and_carries_texture_coordinates():
    verts, faces = _sphere_soup()
    uv = _uv(verts)
    new_verts, new_faces, corner_uv = render_lod.decimate(verts, faces, uv, faces, max_faces=500)
    assert len(faces) == 5120 and len(new_faces) <= 510
    # a soup decimated without welding loses most of its surface (each triangle shrinks alone)
    assert _area(new_verts, new_faces) == pytest.approx(_area(verts, faces), rel=0.03)
    assert corner_uv.shape == (3 * len(new_faces), 2)
    # away from the longitude seam, each corner's coordinates are those of its position
    corners = new_verts[new_faces].reshape(-1, 3)
    expected = _uv(corners / np.linalg.norm(corners, axis=1, keepdims=True))
    off_seam = np.abs(expected[:, 0] - 0.5) < 0.4
    assert np.median(np.abs(corner_uv - expected)[off_seam]) < 0.01
    untextured = render_lod.decimate(verts, faces, None, None, max_faces=500)
    assert untextured[2] is None and len(untextured[1]) <= 510


SCENE = """
<mujoco>
  <asset>
    <texture name="globe" type="2d" file="{texture}"/>
    <material name="globe" texture="globe"/>
    <mesh name="ball" file="{mesh}" scale="0.1 0.1 0.1"/>
  </asset>
  <worldbody>
    <light pos="0 -0.5 1.5" dir="0 0.3 -1"/>
    <camera name="front" pos="0 -0.8 0.3" xyaxes="1 0 0 0 0.35 1"/>
    <geom name="floor" type="plane" size="1 1 0.1" rgba="0.6 0.6 0.6 1"/>
    <body name="ball" pos="0 0 0.15">
      <freejoint/>
      <geom name="ball_collision" type="sphere" size="0.1" group="0" rgba="0 0 0 0"/>
      <geom name="ball_visual" type="mesh" mesh="ball" contype="0" conaffinity="0" group="1" material="globe"/>
    </body>
    <body name="fixture" pos="0.25 0 0.05">
      <geom name="fixture_visual" type="mesh" mesh="ball" contype="0" conaffinity="0" group="1" rgba="0.1 0.8 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture()
def scene(tmp_path):
    import imageio.v2 as imageio

    verts, faces = _sphere_soup()
    uv = _uv(verts)
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in verts] + [f"vt {u:.7f} {v:.7f}" for u, v in uv]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
    (tmp_path / "ball.obj").write_text("\n".join(lines) + "\n")
    stripes = np.zeros((64, 128, 3), np.uint8)  # red / blue bands of longitude: the pictures see the texture
    stripes[:, (np.arange(128) // 16) % 2 == 0] = (220, 40, 40)
    stripes[:, (np.arange(128) // 16) % 2 == 1] = (40, 40, 220)
    imageio.imwrite(tmp_path / "globe.png", stripes)
    return SCENE.format(texture=tmp_path / "globe.png", mesh=tmp_path / "ball.obj")


@pytest.fixture()
def freed():
    """Sims to free at the end of the test, each with its own GL context current: robosuite's sim and
    render context reference each other, so a sim left to the garbage collector frees its GL objects
    by id in whichever context is current when the collector runs, such as a later test's env's."""
    sims = []
    yield sims
    for sim in sims:
        sim._render_context_offscreen.gl_ctx.make_current()
        sim.free()


def _picture(sim) -> np.ndarray:
    sim._render_context_offscreen.gl_ctx.make_current()  # robosuite draws into whichever context is current
    return sim.render(camera_name="front", width=96, height=96).astype(float)


def test_the_twin_draws_coarser_meshes_in_the_same_pictures_and_follows_the_live_model(scene, freed):
    ensure_mujoco_gl()
    from robosuite.utils.binding_utils import MjRenderContextOffscreen, MjSim

    sim = MjSim.from_xml_string(scene)
    MjRenderContextOffscreen(sim, device_id=-1)
    freed.append(sim)
    full = _picture(sim)
    twin = render_lod.attach(sim, scene, max_faces=300)
    assert sim.model._model.mesh_facenum[0] == 5120 and twin.mesh_facenum[0] <= 310
    coarse = _picture(sim)
    # the pictures agree but for the silhouette's and stripes' edges; hiding the ball changes them far more
    assert np.abs(coarse - full).mean() < 4.0
    # LIBERO places fixtures by moving bodies of the live model, robots move joints: the twin follows both
    sim.model._model.body_pos[2] = (-0.25, 0.0, 0.05)
    sim.data._data.qpos[:3] = (0.1, 0.0, 0.3)
    sim.forward()
    moved = _picture(sim)
    assert np.abs(moved - coarse).mean() > 4.0
    reference = MjSim.from_xml_string(scene)
    MjRenderContextOffscreen(reference, device_id=-1)
    freed.append(reference)
    reference.model._model.body_pos[2] = (-0.25, 0.0, 0.05)
    reference.data._data.qpos[:3] = (0.1, 0.0, 0.3)
    reference.forward()
    assert np.abs(moved - _picture(reference)).mean() < 4.0


@pytest.mark.slow
def test_the_twin_never_reaches_the_physics(scene, freed):
    ensure_mujoco_gl()
    from robosuite.utils.binding_utils import MjRenderContextOffscreen, MjSim

    plain, drawn = MjSim.from_xml_string(scene), MjSim.from_xml_string(scene)
    for sim in (plain, drawn):
        MjRenderContextOffscreen(sim, device_id=-1)
    freed.extend((plain, drawn))
    render_lod.attach(drawn, scene, max_faces=300)
    for sim in (plain, drawn):
        sim.data._data.qvel[:3] = (0.3, -0.2, 0.5)
        for _ in range(200):
            sim.step()
            _picture(sim)
    assert np.array_equal(plain.data._data.qpos, drawn.data._data.qpos)


def test_a_twin_of_another_scene_is_refused(scene):
    import mujoco

    other = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='sphere' size='0.1'/></worldbody></mujoco>")
    with pytest.raises(RuntimeError, match="does not match"):
        render_lod.twin_model(scene, other, max_faces=300)


def test_the_twin_draws_a_resized_primitive_resized(scene, freed):
    # The LIBERO-style size variant grows cubes on the live model after it is compiled.
    ensure_mujoco_gl()
    from robosuite.utils.binding_utils import MjRenderContextOffscreen, MjSim

    boxed = scene.replace(
        '<body name="fixture"',
        '<geom name="box" type="box" pos="-0.3 0 0.05" size="0.03 0.03 0.03" rgba="0.9 0.9 0.1 1"/>\n    <body name="fixture"',
    )
    sim, reference = MjSim.from_xml_string(boxed), MjSim.from_xml_string(boxed)
    for s in (sim, reference):
        MjRenderContextOffscreen(s, device_id=-1)
    freed.extend((sim, reference))
    render_lod.attach(sim, boxed, max_faces=300)
    before = _picture(sim)
    coarser = np.abs(before - _picture(reference)).mean()  # what the decimated ball alone changes
    box = sim.model.geom_name2id("box")
    for s in (sim, reference):
        s.model._model.geom_size[box] = (0.08, 0.08, 0.08)
        s.forward()
    grown, expected = _picture(sim), _picture(reference)
    assert np.abs(grown - before).mean() > 2.0
    assert np.abs(grown - expected).mean() == pytest.approx(coarser, abs=0.3)
