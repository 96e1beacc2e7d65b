"""Coarser visual meshes for rendering only: a render twin of a robosuite simulation.

LIBERO's scenes hold ~300k visual faces (a scanned bowl alone 42k), and Mesa's llvmpipe transforms
vertices on one thread, so a 64 px observation costs as much as a 640 px one. The twin is a second
MuJoCo model compiled from the same MJCF with every visual-only mesh (used by no colliding geom)
decimated to at most ``max_faces`` faces, texture coordinates carried along. Physics never sees it:
the simulation keeps its own model and data, and before each render the twin's data take the
simulation's joint and mocap state and recompute the kinematics. So the actions, states and
success checks of an episode are those of the full model; only the pictures are coarser.

``fast_simplification`` (a wrapper of Fast-Quadric-Mesh-Simplification) does the decimation;
the rest is here because robosuite has no hook for rendering another model.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# Decimated (vertices, faces, texcoords) per (mesh file, scale, max_faces): a hard reset recompiles
# the same meshes for every episode, and decimating LIBERO's set takes seconds.
_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}


# Model fields the suites change on the live model after it is compiled, copied to the twin before
# each render: LIBERO places fixtures (cabinets, racks) by moving their bodies; robosuite colours
# sites and geoms for its visualisations; camera and light settings for robustness variants.
SYNCED_FIELDS = (
    "body_pos",
    "body_quat",
    "geom_rgba",
    "site_rgba",
    "mat_rgba",
    "cam_pos",
    "cam_quat",
    "cam_fovy",
    "light_pos",
    "light_dir",
    "light_diffuse",
    "light_ambient",
    "light_specular",
)


def visual_only_meshes(model) -> set[int]:
    """Ids of meshes that only non-colliding geoms use (their shape cannot reach the physics
    through contacts; their inertia does not matter since the twin is never stepped)."""
    import mujoco

    colliding: set[int] = set()
    used: set[int] = set()
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        mesh = int(model.geom_dataid[g])
        used.add(mesh)
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            colliding.add(mesh)
    return used - colliding


def _mesh_in_file_frame(model, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Mesh ``i``'s scaled vertices in its file's frame (MuJoCo's compiler moves them to the mesh's
    inertial frame and records the move in mesh_pos / mesh_quat), faces, texcoords, face texcoords."""
    import mujoco

    va, vn = model.mesh_vertadr[i], model.mesh_vertnum[i]
    fa, fn = model.mesh_faceadr[i], model.mesh_facenum[i]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.mesh_quat[i])
    verts = model.mesh_vert[va : va + vn].astype(np.float64) @ rot.reshape(3, 3).T + model.mesh_pos[i]
    faces = model.mesh_face[fa : fa + fn].astype(np.int64)
    ta, tn = model.mesh_texcoordadr[i], model.mesh_texcoordnum[i]
    if ta < 0 or tn == 0:
        return verts, faces, None, None
    return verts, faces, model.mesh_texcoord[ta : ta + tn].astype(np.float64), model.mesh_facetexcoord[fa : fa + fn]


def decimate(
    verts: np.ndarray,
    faces: np.ndarray,
    texcoords: np.ndarray | None,
    face_texcoords: np.ndarray | None,
    max_faces: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """At most about ``max_faces`` faces of a triangle mesh, and the texture coordinates of each new
    face's corners (``(3 * faces, 2)``, None without a texture).

    Meshes from OBJ and STL files arrive as triangle soups (every face its own three vertices), which
    a quadric decimator cannot collapse: vertices are welded by position first. Each new corner then
    takes its coordinates from the nearest original face (found for a point nudged towards its
    face's centre, so the three corners of a face read the same texture chart), by barycentric
    interpolation clamped to that face."""
    import fast_simplification
    from scipy.spatial import cKDTree

    welded, index = np.unique(np.round(verts, 7), axis=0, return_inverse=True)
    index = index.reshape(-1)
    new_verts, new_faces = fast_simplification.simplify(welded, index[faces], target_count=max_faces)
    if texcoords is None:
        return new_verts, new_faces, None
    tri = verts[faces]  # (F, 3, 3) original faces
    tri_uv = texcoords[face_texcoords]  # (F, 3, 2)
    corners = new_verts[new_faces]  # (F', 3, 3)
    probes = 0.9 * corners + 0.1 * corners.mean(axis=1, keepdims=True)
    _, nearest = cKDTree(tri.mean(axis=1)).query(probes.reshape(-1, 3))
    weights = _barycentric(probes.reshape(-1, 3), tri[nearest])
    uv = np.einsum("nk,nkd->nd", weights, tri_uv[nearest])
    return new_verts, new_faces, uv


def _barycentric(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Barycentric weights of each point's projection on its triangle, clamped inside it."""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    denom = d00 * d11 - d01 * d01
    denom = np.where(np.abs(denom) < 1e-30, 1e-30, denom)  # a degenerate face reads its first corner
    w1 = (d11 * d20 - d01 * d21) / denom
    w2 = (d00 * d21 - d01 * d20) / denom
    # the three weights sum to 1, so one is at least 1/3 and the clipped sum is never 0
    weights = np.clip(np.stack([1 - w1 - w2, w1, w2], 1), 0.0, None)
    return weights / weights.sum(1, keepdims=True)


def twin_model(xml: str, model, max_faces: int):
    """The MJCF ``xml`` (which compiled to ``model``) compiled again with its visual-only meshes over
    ``max_faces`` faces decimated: same bodies, joints, geoms, cameras and lights, in the same order."""
    import mujoco

    spec = mujoco.MjSpec.from_string(xml)
    coarse = visual_only_meshes(model)
    for mesh in spec.meshes:
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MESH, mesh.name)
        if i not in coarse or model.mesh_facenum[i] <= max_faces:
            continue
        # A mesh given inline in the MJCF has no file to key it by: decimated afresh each time.
        key = (mesh.file, tuple(float(s) for s in mesh.scale), max_faces) if mesh.file else None
        cached = _CACHE.get(key) if key else None
        verts, faces, uv = cached or decimate(*_mesh_in_file_frame(model, i), max_faces)
        if key:
            _CACHE[key] = (verts, faces, uv)
        mesh.file = ""
        mesh.scale = [1.0, 1.0, 1.0]  # the vertices are scaled already
        mesh.uservert = verts.astype(np.float32).ravel()
        mesh.userface = faces.astype(np.int32).ravel()
        if uv is not None:  # one texture coordinate per face corner
            mesh.usertexcoord = uv.astype(np.float32).ravel()
            mesh.userfacetexcoord = np.arange(3 * len(faces), dtype=np.int32)
    twin = spec.compile()
    if (twin.ngeom, twin.nbody, twin.nq, twin.ncam, twin.nlight) != (
        model.ngeom,
        model.nbody,
        model.nq,
        model.ncam,
        model.nlight,
    ):
        raise RuntimeError("the render twin's model does not match the simulation's (MJCF recompiled differently)")
    return twin


def attach(sim, xml: str, max_faces: int) -> Any:
    """Make ``sim``'s offscreen render context draw the decimated twin of its model, synced to the
    simulation's state at each render, with the context's settings as they are (buffer size,
    samples, shadow map, scene flags: configure the context first). Returns the twin model. Call
    again after a hard reset (a new simulation and context)."""
    import mujoco
    from robosuite.utils.binding_utils import MjSim

    twin = MjSim(twin_model(xml, sim.model._model, max_faces))
    ctx = sim._render_context_offscreen
    ctx.gl_ctx.make_current()
    full, coarse = ctx.model._model, twin.model._model
    coarse.vis.global_.offwidth, coarse.vis.global_.offheight = full.vis.global_.offwidth, full.vis.global_.offheight
    coarse.vis.quality.offsamples, coarse.vis.quality.shadowsize = (
        full.vis.quality.offsamples,
        full.vis.quality.shadowsize,
    )
    flags = np.array(ctx.scn.flags)
    ctx.con.free()
    ctx.model, ctx.data = twin.model, twin.data
    ctx.scn = mujoco.MjvScene(coarse, maxgeom=10000)
    ctx.scn.flags[:] = flags
    ctx._set_mujoco_context_and_buffers()
    full_render = type(ctx).render
    # The size variant of the LIBERO-style suites resizes cubes and cylinders on the live model; a
    # primitive's size is its shape, a mesh's is not (the twin's meshes are the decimated ones).
    primitives = np.flatnonzero(sim.model._model.geom_type != mujoco.mjtGeom.mjGEOM_MESH)

    def render(width, height, camera_id=None, segmentation=False):
        m, d, td = sim.model._model, sim.data._data, twin.data._data
        td.qpos[:], td.mocap_pos[:], td.mocap_quat[:] = d.qpos, d.mocap_pos, d.mocap_quat
        for field in SYNCED_FIELDS:
            getattr(coarse, field)[:] = getattr(m, field)
        coarse.geom_size[primitives] = m.geom_size[primitives]
        for field in ("ambient", "diffuse", "specular"):  # the lighting variant scales the headlight too
            getattr(coarse.vis.headlight, field)[:] = getattr(m.vis.headlight, field)
        mujoco.mj_kinematics(coarse, td)
        mujoco.mj_comPos(coarse, td)
        mujoco.mj_camlight(coarse, td)
        return full_render(ctx, width, height, camera_id, segmentation)

    ctx.render = render
    ctx._lod_twin = twin  # kept alive with the context
    return coarse
