"""What a `Recorder` draws of the MJCF scene: the geoms in their bodies' frames, the bodies'
poses as the run moves them, the traced sites and the goal points.

Each body is an entity ``scene/<body>`` holding its world pose (``Transform3D``); its visible
geoms are its children ``scene/<body>/<geom>``, static, each with its pose in the body's frame
and its shape, so moving a body's transform moves its geoms (an arm's links, a pushed ball).
Bodies that cannot move (the world and what is welded to it) get a static pose; the others
get one pose per logged state (``send_states``). Traced sites (``Task.trace``: what the cost
names, the end effector) are marked as ``scene/<body>/sites/<site>``, and each goal point as
``goal/<kind>/<name>`` or ``goal/qpos_target`` (``mjx_mppi.recording._state.goal_names``).
``mjx_mppi.recording._recorder`` owns the stream and the timelines; this module only turns a model
and
poses into Rerun archetypes. Height fields and SDF geoms are not drawn.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import mujoco
import numpy as np
import rerun as rr

from mjx_mppi.recording._state import StatePoses, moving_bodies

# MuJoCo's compiled default rgba: a geom left at it shows its material's colour, any other
# value takes precedence over the material (MJCF reference, geom/rgba).
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
# mjvOption's default geomgroup shows groups 0, 1 and 2; higher groups are conventionally
# collision-only or hidden geometry.
_NUM_VISIBLE_GEOM_GROUPS = 3
# The colour of a geom the MJCF leaves at the default grey, by its role (record_state.ROLES):
# robot, obstacles, objects and world told apart even in an uncoloured scene.
ROLE_RGBA = {
    "world": (0.45, 0.45, 0.5, 1.0),
    "obstacle": (0.75, 0.35, 0.25, 1.0),
    "robot": (0.25, 0.5, 0.9, 1.0),
    "object": (0.95, 0.75, 0.2, 1.0),
    "target": (0.25, 0.8, 0.4, 0.6),
}
_GOAL_RGBA = (40, 255, 120, 255)
_SITE_RGBA = (255, 255, 255, 255)
_MARKER_RADIUS = rr.components.Radius.ui_points(8.0)
_SITE_RADIUS = rr.components.Radius.ui_points(4.0)


def body_path(model: mujoco.MjModel, body: int) -> str:
    """``scene/<body name>`` (``scene/body<id>`` for an unnamed body)."""
    return f"scene/{mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f'body{body}'}"


def log_scene(
    stream: rr.RecordingStream,
    model: mujoco.MjModel,
    data: mujoco.MjData | None,
    roles: Sequence[str],
    traced_sites: Sequence[str] = (),
) -> None:
    """Logs, static: every visible geom (groups 0-2, alpha > 0) as ``scene/<body>/<geom>`` in
    its body's frame with its ``role`` (``roles[geom]``), the world pose of every body that
    cannot move (from ``data``, ``None``: ``qpos0``, after a forward pass on a copy), and a
    marker for each site named in ``traced_sites``."""
    # A copy, so that the caller's data is not changed by the forward pass.
    start = mujoco.MjData(model) if data is None else copy.copy(data)
    mujoco.mj_forward(model, start)
    for body in np.flatnonzero(~moving_bodies(model)):
        if body != 0:  # the world frame is the identity
            stream.log(
                body_path(model, body), _pose(start.xpos[body], start.xquat[body]), static=True
            )
    for geom in range(model.ngeom):
        rgba = _geom_rgba(model, geom, roles[geom])
        if model.geom_group[geom] >= _NUM_VISIBLE_GEOM_GROUPS or rgba[3] == 0:
            continue
        shape = _geom_shape(model, start, geom, (rgba * 255).round().astype(np.uint8))
        if shape is None:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or f"geom{geom}"
        entity_path = f"{body_path(model, model.geom_bodyid[geom])}/{name}"
        local = _pose(model.geom_pos[geom], model.geom_quat[geom])
        stream.log(entity_path, local, shape, rr.AnyValues(role=roles[geom]), static=True)
    for site_name in traced_sites:
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name)
        marker = rr.Points3D(
            [[0.0, 0.0, 0.0]], colors=_SITE_RGBA, radii=_SITE_RADIUS, labels=site_name
        )
        entity_path = f"{body_path(model, model.site_bodyid[site])}/sites/{site_name}"
        stream.log(
            entity_path, _pose(model.site_pos[site], model.site_quat[site]), marker, static=True
        )


def send_states(
    stream: rr.RecordingStream,
    model: mujoco.MjModel,
    poses: Sequence[StatePoses],
    goal_names: Sequence[str],
    indexes: list,
) -> None:
    """Logs S states at the S rows of ``indexes`` (``rr.TimeColumn``s): the world pose of every
    body that can move (``scene/<body>``) and each goal point (``goal/<name>``), one call per
    entity for all S rows."""
    body_pos = np.stack([p.body_pos for p in poses])
    body_quat = np.stack([p.body_quat for p in poses])
    for body in np.flatnonzero(moving_bodies(model)):
        columns = rr.Transform3D.columns(
            translation=body_pos[:, body], quaternion=np.roll(body_quat[:, body], -1, axis=1)
        )
        stream.send_columns(body_path(model, body), indexes=indexes, columns=columns)
    goals = np.stack([p.goals for p in poses])
    for g, name in enumerate(goal_names):
        columns = rr.Points3D.columns(
            positions=goals[:, g],
            colors=np.tile(_GOAL_RGBA, (len(poses), 1)),
            radii=np.full(len(poses), _MARKER_RADIUS),
        )
        stream.send_columns(f"goal/{name}", indexes=indexes, columns=columns)


def _pose(translation: np.ndarray, quaternion_wxyz: np.ndarray) -> rr.Transform3D:
    """A ``Transform3D`` from a position and a MuJoCo (w first) quaternion."""
    return rr.Transform3D(
        translation=translation, quaternion=rr.Quaternion(xyzw=np.roll(quaternion_wxyz, -1))
    )


def _geom_rgba(model: mujoco.MjModel, geom: int, role: str) -> np.ndarray:
    """(4,) float rgba in [0, 1] as MuJoCo's renderer picks it, or the role's colour when the
    MJCF leaves the geom at the default grey without a material."""
    material = model.geom_matid[geom]
    rgba = model.geom_rgba[geom]
    if np.array_equal(rgba, _DEFAULT_GEOM_RGBA):
        return (
            model.mat_rgba[material]
            if material >= 0
            else np.asarray(ROLE_RGBA[role], dtype=np.float32)
        )
    return rgba


def _geom_shape(  # noqa: PLR0911 - one return per MuJoCo geom type
    model: mujoco.MjModel, start: mujoco.MjData, geom: int, colour: np.ndarray
) -> rr.AsComponents | None:
    """The geom's shape in its own frame (MuJoCo's axis conventions), or None if not drawn."""
    kind = model.geom_type[geom]
    size = model.geom_size[geom]
    solid = rr.components.FillMode.Solid
    if kind == mujoco.mjtGeom.mjGEOM_PLANE:
        return rr.Mesh3D(
            vertex_positions=_plane_corners(model, start, geom),
            triangle_indices=[[0, 1, 2], [0, 2, 3]],
            vertex_normals=np.tile([0.0, 0.0, 1.0], (4, 1)),
            albedo_factor=colour,
        )
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[np.full(3, size[0])], colors=colour, fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size], colors=colour, fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size], colors=colour, fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return rr.Cylinders3D(lengths=2 * size[1], radii=size[0], colors=colour, fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        # Rerun's capsule runs from its origin along +z; MuJoCo's is centred on the geom frame.
        return rr.Capsules3D(
            lengths=2 * size[1],
            radii=size[0],
            translations=[[0.0, 0.0, -size[1]]],
            colors=colour,
            fill_mode=solid,
        )
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        return _mesh(model, model.geom_dataid[geom], colour)
    return None


def _plane_corners(model: mujoco.MjModel, start: mujoco.MjData, geom: int) -> np.ndarray:
    """(4, 3) corners of a plane geom in its frame, counter-clockwise seen from +z.

    An infinite side (size 0) spans the model's extent either side of the model's centre
    projected on the plane: the viewer frames its camera on everything drawn, and a floor much
    larger than the scene would leave the scene a speck.
    """
    size = model.geom_size[geom, :2]
    rotation = start.geom_xmat[geom].reshape(3, 3)
    centre = (rotation.T @ (model.stat.center - start.geom_xpos[geom]))[:2]
    infinite = size == 0
    half = np.where(infinite, model.stat.extent, size)
    offset = np.where(infinite, centre, 0.0)
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    return np.column_stack([offset + signs * half, np.zeros(4)])


def _mesh(model: mujoco.MjModel, mesh: int, colour: np.ndarray) -> rr.Mesh3D:
    """A mesh asset in its geom's frame (the compiler already moved it there)."""
    first_vertex, num_vertices = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    first_face, num_faces = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    vertices = model.mesh_vert[first_vertex : first_vertex + num_vertices]
    faces = model.mesh_face[first_face : first_face + num_faces]
    # Area-weighted vertex normals for shading: MuJoCo's mesh_normal are indexed per face
    # corner, not per vertex as Rerun's Mesh3D needs.
    edge_1 = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    edge_2 = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    face_normals = np.cross(edge_1, edge_2)
    normals = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normals)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return rr.Mesh3D(
        vertex_positions=vertices,
        triangle_indices=faces,
        vertex_normals=normals,
        albedo_factor=colour,
    )
