"""What a `Recorder` draws: the MJCF scene, the sampled and planned paths, the weight charts.

Functions that turn a model or planner output into Rerun archetypes and log them on a given
stream, at whatever timeline values the caller set. ``mjx_mppi.record`` owns the stream, the
timelines and the input checks, and is the only module that imports this one (both import
rerun; ``import mjx_mppi`` imports neither). Height fields and SDF geoms are not drawn.

The entity paths of a recording (``<field>`` is a `Diagnostics` field name, ``<name>`` an MPC
metric name). This module draws ``scene``, ``plan/samples``, ``plan/mean``, ``weights``,
``mpc/executed`` and ``mpc/plan``; ``Recorder`` logs the others:

============================ ================ ===================== ============================
entity path                  archetype        timelines             content
============================ ================ ===================== ============================
``scene/<body>/<geom>``      Transform3D +    static                every visible geom (groups
                             Boxes3D,                               0-2, alpha > 0) at the start
                             Ellipsoids3D,                          state: type, size, pose,
                             Capsules3D,                            colour (geom rgba, else its
                             Cylinders3D or                         material's); planes as a
                             Mesh3D                                 quad, meshes from the
                                                                    model's vertices and faces
``/``                        ViewCoordinates  static                world frame, right-handed,
                                                                    z up (MuJoCo's)
``plan/samples/feasible``    LineStrips3D +   iteration [mpc_step]  logged feasible samples' body
                             AnyValues                              paths coloured by weight
                             ``weight``                             (viridis, 0 to the largest
                                                                    logged weight); ``weight``
                                                                    holds each one's normalised
                                                                    weight
``plan/samples/infeasible``  LineStrips3D     iteration [mpc_step]  logged infeasible samples
``plan/mean``                LineStrips3D     iteration [mpc_step]  body path of the mean
``plan/controls/<j>``        BarChart         iteration [mpc_step]  mean control sequence of
                                                                    planner actuator j, (T,)
``weights/histogram``        BarChart         iteration [mpc_step]  histogram of log10(N wbar)
                                                                    over all N normalised
                                                                    weights, equal bins on
                                                                    [-4, log10 N]: 0 is the
                                                                    uniform weight; smaller
                                                                    ones (infeasible included)
                                                                    count in the first bin, so
                                                                    the counts sum to N
``weights/sorted``           BarChart         iteration [mpc_step]  all N normalised weights,
                                                                    largest first
``diagnostics/<field>``      Scalars          iteration [mpc_step]  free_energy, mean_cost,
                                                                    best_sample_cost, grad_norm,
                                                                    ess, acceptance, step_size,
                                                                    status; non-finite values
                                                                    are not logged
``diagnostics/events``       TextLog          iteration [mpc_step]  one warning per iteration
                                                                    whose status is not 0
``mpc/executed``             LineStrips3D     mpc_step              executed body path so far
``mpc/plan``                 LineStrips3D     mpc_step              body path of the chosen plan
``mpc/metrics/<name>``       Scalars          mpc_step              per-step metrics (cost,
                                                                    acceptance, solve time, ...)
============================ ================ ===================== ============================
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import rerun as rr

if TYPE_CHECKING:
    from mjx_mppi.datatypes import IterationInfo as Trace

# MuJoCo's compiled default rgba: a geom left at it shows its material's colour, any other
# value takes precedence over the material (MJCF reference, geom/rgba).
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
# mjvOption's default geomgroup shows groups 0, 1 and 2; higher groups are conventionally
# collision-only or hidden geometry.
_NUM_VISIBLE_GEOM_GROUPS = 3

# Lower edge of the weight histogram in log10(N wbar): a sample at 1e-4 of the uniform weight
# already contributes nothing visible to the update, and a fixed range keeps the axis still
# while scrubbing iterations.
_LOG_RELATIVE_WEIGHT_FLOOR = -4.0
# Viridis at 0, 0.25, 0.5, 0.75 and 1: weight -> colour without a matplotlib dependency.
_VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64
)
_INFEASIBLE_RGBA = (230, 60, 60, 110)
_MEAN_RGBA = (255, 255, 255, 255)
_EXECUTED_RGBA = (255, 160, 0, 255)
_MPC_PLAN_RGBA = (0, 200, 255, 255)
# In UI points (negative radii in Rerun), so lines read the same at any scene scale.
_SAMPLE_RADIUS = rr.components.Radius.ui_points(1.0)
_PATH_RADIUS = rr.components.Radius.ui_points(3.0)


def log_scene(
    stream: rr.RecordingStream, model: mujoco.MjModel, data: mujoco.MjData | None
) -> None:
    """Logs every visible geom (groups 0-2, alpha > 0) as ``scene/<body>/<geom>``, static, at the
    pose of ``data`` after a forward pass on a copy (``None``: ``qpos0``)."""
    # A copy, so that the caller's data is not changed by the forward pass.
    start = mujoco.MjData(model) if data is None else copy.copy(data)
    mujoco.mj_forward(model, start)
    for geom in range(model.ngeom):
        rgba = _geom_rgba(model, geom)
        if model.geom_group[geom] >= _NUM_VISIBLE_GEOM_GROUPS or rgba[3] == 0:
            continue
        shape = _geom_shape(model, start, geom, (rgba * 255).round().astype(np.uint8))
        if shape is None:
            continue
        quaternion_wxyz = np.empty(4)
        mujoco.mju_mat2Quat(quaternion_wxyz, start.geom_xmat[geom])
        body = model.geom_bodyid[geom]
        entity_path = [
            "scene",
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}",
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or f"geom{geom}",
        ]
        pose = rr.Transform3D(
            translation=start.geom_xpos[geom],
            quaternion=rr.Quaternion(xyzw=np.roll(quaternion_wxyz, -1)),
        )
        stream.log(entity_path, pose, shape, static=True)


def _geom_rgba(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """(4,) float rgba in [0, 1] as MuJoCo's renderer picks it."""
    material = model.geom_matid[geom]
    rgba = model.geom_rgba[geom]
    if material >= 0 and np.array_equal(rgba, _DEFAULT_GEOM_RGBA):
        return model.mat_rgba[material]
    return rgba


def _geom_shape(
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


def log_samples(stream: rr.RecordingStream, trace: Trace, k: int, histogram_bins: int) -> None:
    """Logs iteration k of ``trace``: ``plan/samples/*``, ``plan/mean`` and ``weights/*``.

    Reads ``sample_positions[k]`` (M, T+1, 3), ``sample_weights[k]`` and
    ``sample_feasible[k]`` (M,), ``weights[k]`` (N,) and ``mean_positions[k]`` (T+1, 3);
    ``histogram_bins`` equal bins of log10(N wbar) on [-4, log10 N].
    """
    positions = np.asarray(trace.sample_positions[k], dtype=np.float32)
    sample_weights = np.asarray(trace.sample_weights[k], dtype=np.float64)
    feasible = np.asarray(trace.sample_feasible[k], dtype=bool)
    weights = np.asarray(trace.weights[k], dtype=np.float64)

    feasible_weights = sample_weights[feasible]
    # Colour relative to the heaviest logged sample: absolute weights shrink as 1/N.
    heaviest = feasible_weights.max(initial=0.0)
    relative_weights = feasible_weights / heaviest if heaviest > 0 else feasible_weights
    stream.log(
        "plan/samples/feasible",
        rr.LineStrips3D(
            positions[feasible], colors=_viridis(relative_weights), radii=_SAMPLE_RADIUS
        ),
        rr.AnyValues(weight=feasible_weights),
    )
    stream.log(
        "plan/samples/infeasible",
        rr.LineStrips3D(positions[~feasible], colors=_INFEASIBLE_RGBA, radii=_SAMPLE_RADIUS),
    )
    stream.log(
        "plan/mean",
        rr.LineStrips3D(
            [np.asarray(trace.mean_positions[k], dtype=np.float32)],
            colors=_MEAN_RGBA,
            radii=_PATH_RADIUS,
        ),
    )
    # Clipping at the floor keeps zero weights (log10 0 = -inf) in the first bin.
    floor, ceiling = _LOG_RELATIVE_WEIGHT_FLOOR, np.log10(weights.size)
    relative = np.log10(np.maximum(weights * weights.size, 10.0**floor))
    edges = np.linspace(floor, ceiling, histogram_bins + 1)
    counts, _ = np.histogram(relative, bins=edges)
    stream.log(
        "weights/histogram",
        rr.BarChart(counts, abscissa=0.5 * (edges[:-1] + edges[1:]), widths=np.diff(edges)),
    )
    stream.log("weights/sorted", rr.BarChart(np.sort(weights)[::-1]))


def log_mpc_paths(stream: rr.RecordingStream, executed_positions: np.ndarray, plan_positions: np.ndarray) -> None:
    """Logs ``mpc/executed`` from (S, 3) and ``mpc/plan`` from (T+1, 3) world positions."""
    stream.log(
        "mpc/executed",
        rr.LineStrips3D([executed_positions], colors=_EXECUTED_RGBA, radii=_PATH_RADIUS),
    )
    stream.log(
        "mpc/plan",
        rr.LineStrips3D([plan_positions], colors=_MPC_PLAN_RGBA, radii=_PATH_RADIUS),
    )


def _viridis(fraction: np.ndarray) -> np.ndarray:
    """(n,) values in [0, 1] -> (n, 3) uint8 colours."""
    anchors = np.linspace(0.0, 1.0, len(_VIRIDIS))
    fraction = np.clip(fraction, 0.0, 1.0)
    channels = [np.interp(fraction, anchors, _VIRIDIS[:, c]) for c in range(3)]
    return np.stack(channels, axis=-1).round().astype(np.uint8)
