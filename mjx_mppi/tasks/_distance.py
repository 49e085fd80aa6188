"""Closed-form robot-obstacle signed distances from MJX body poses (traceable, no host sync).

``make_min_distance(mj_model, spec)`` returns a traceable function that computes the smallest
robot x obstacle signed distance from the body poses in an ``mjx.Data``, for an
``ObstacleSpec`` from ``collision.resolve_obstacles``: closed-form distances for the geom-type
pairs in ``PAIR_TYPES``. Exact (the numbers C MuJoCo's ``mj_geomDistance`` reports, within
5e-5 m in float32, penetrations and parallel capsules included): sphere, capsule and box
against sphere, capsule, box and plane; cylinder against sphere and plane; ellipsoid against
plane (capsule-box in penetration: the true depth, where MuJoCo's is shallower). Conservative,
``CONSERVATIVE_PAIR_TYPES`` (never larger than the true signed distance, equal to it when the
geoms are apart): capsule-cylinder, cylinder-box, cylinder-cylinder. Box and cylinder pairs are
in ``mjx_mppi.tasks._distance_box``, with the bounds (tests/test_collision.py,
tests/test_collision_box.py). This module replaces MJX's own collision pass for robot-obstacle
pairs, which collides every candidate pair with full contact frames and poses every geom, where
the rollout only needs one number per state (docs/BENCHMARKS.md, "Measurements behind design
choices"). Geoms of static bodies (welded to the world, not mocap) are posed once on the host;
only the moving geoms are posed per state, from their body's pose.

The pose convention: ``mjx.step`` with Euler, implicit or implicitfast runs kinematics before
integrating, so after a step the body poses describe the state *before* it, and the last state
of a rollout needs its own ``mjx.kinematics`` pass. (RK4 leaves the poses of its last stage,
which is neither state: there every state needs its own pass.) In a rollout's scan body
(states 1..T need distances; state 0 is the start)::

    min_distance = distance.make_min_distance(mj_model, spec)

    def step(data, ctrl):
        data = mjx.step(model, data.replace(ctrl=ctrl))
        return data, min_distance(data)                  # distance of the state before the step

    final, dist = jax.lax.scan(step, data0, controls)     # dist[t]: state t, t = 0..T-1
    last = min_distance(mjx.kinematics(model, final))
    dist = jnp.concatenate([dist[1:], last[None]])         # (T,): states 1..T

This module is the lower layer: it imports only ``distance_box`` (a leaf of the package, pure
geometry) and takes any ``GeomPairs`` (``collision.ObstacleSpec`` is one).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi._mjx import import_mjx
from mjx_mppi.tasks import _distance_box as distance_box

mjx = import_mjx()

_G = mujoco.mjtGeom


class GeomPairs(Protocol):
    """The geoms to measure (``collision.ObstacleSpec`` has these fields): every robot geom
    against every obstacle geom, with each geom's ``mjtGeom`` type in the same order."""

    robot_geoms: tuple[int, ...]
    obstacle_geoms: tuple[int, ...]
    robot_types: tuple[int, ...]
    obstacle_types: tuple[int, ...]


def make_pair_distances(mj_model: mujoco.MjModel, spec: GeomPairs) -> Callable[..., jax.Array]:
    """``distances(data, variant=None) -> (len(robot_geoms) * len(obstacle_geoms),)``: the signed
    distance
    of every robot x obstacle geom pair (metres, negative when penetrating), in robot-major
    order (each robot geom against every obstacle geom, as ``collision.pairs`` lists them), for
    the geom poses in ``data``.

    Poses come from the bodies' ``data.xpos`` (nbody, 3) / ``data.xmat`` (nbody, 3, 3): run
    ``mjx.kinematics`` first if qpos changed (after ``mjx.step`` with Euler or implicit
    integrators they describe the state *before* the step). Only the geoms named in ``spec``
    are posed, each from its body's pose and its local offset, not every geom as MJX's
    kinematics does. Geoms of static bodies (welded to the world, not mocap) are constants,
    posed once here on the host with C MuJoCo's kinematics; sizes come from ``mj_model``.
    Closed form for every pair in ``PAIR_TYPES``: the distance C MuJoCo's
    ``mj_geomDistance`` reports, or a lower bound of it for ``CONSERVATIVE_PAIR_TYPES``
    (module docstring). Traceable, no host sync; vmap it for a batch. ``variant`` (a
    ``randomize.GeomVariant``: ``size (ngeom, 3)``, ``shift (ngeom, 3)``) replaces the model's
    geom sizes and moves each static geom by its world-frame shift (a model variant of
    ``mjx_mppi.tasks._randomize``, whose MJX geometry moves alike).
    """
    dtype = jnp.result_type(float)

    groups = []
    order = []
    for kinds, (geoms_a, geoms_b, index) in _grouped(spec).items():
        sizes = tuple(jnp.asarray(mj_model.geom_size[geoms], dtype) for geoms in (geoms_a, geoms_b))
        groups.append((kinds, (geoms_a, geoms_b), sizes))
        order.extend(index)
    inverse = np.argsort(np.asarray(order))
    frames = _geom_frames(mj_model, spec, dtype)

    def distances(d: mjx.Data, variant=None) -> jax.Array:
        """(P,) signed distances of the P robot x obstacle pairs for the body poses in ``d``."""
        posed = {g: _pose(frames[g], d) for g in frames}  # each geom once, whatever groups it is in
        if variant is not None:
            posed = {
                g: (pos + variant.shift[g] if frames[g][0] == "static" else pos, mat)
                for g, (pos, mat) in posed.items()
            }
        out = []
        for kinds, geoms, sizes in groups:
            if variant is not None:
                sizes = tuple(variant.size[np.asarray(g)] for g in geoms)
            a, b = (
                _Geom(
                    kind,
                    jnp.stack([posed[x][0] for x in g]),
                    jnp.stack([posed[x][1] for x in g]),
                    size,
                )
                for kind, g, size in zip(kinds, geoms, sizes)
            )
            out.append(_DISTANCE[kinds](a, b))
        dist = jnp.concatenate(out)
        return dist if np.array_equal(inverse, np.arange(inverse.size)) else dist[inverse]

    return distances


def make_min_distance(mj_model: mujoco.MjModel, spec: GeomPairs) -> Callable[..., jax.Array]:
    """``min_distance(data, variant=None) -> ()``: the smallest robot-obstacle signed distance,
    the minimum of ``make_pair_distances``' (P,) output (see there)."""
    distances = make_pair_distances(mj_model, spec)
    return lambda d, variant=None: jnp.min(distances(d, variant))


def _geom_frames(mj_model: mujoco.MjModel, spec: GeomPairs, dtype) -> dict[int, tuple]:
    """Host-side, once per geom of ``spec``: {geom: frame}. A geom of a static body gets
    ``("static", pos (3,), mat (3, 3))``, its constant world pose from C MuJoCo's kinematics at
    ``qpos0``; any other gets ``(body id, local pos (3,) or None, local mat (3, 3) or None)``,
    None where the local offset or rotation is the identity (no multiply is traced for it)."""
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    frames = {}
    for g in dict.fromkeys(spec.robot_geoms + spec.obstacle_geoms):
        if mj_model.body_weldid[mj_model.geom_bodyid[g]] == 0:
            frames[g] = (
                "static",
                jnp.asarray(data.geom_xpos[g], dtype),
                jnp.asarray(data.geom_xmat[g].reshape(3, 3), dtype),
            )
            continue
        local_mat = np.zeros(9)
        mujoco.mju_quat2Mat(local_mat, mj_model.geom_quat[g])
        local_mat = local_mat.reshape(3, 3)
        local_pos = np.asarray(mj_model.geom_pos[g], np.float64)
        frames[g] = (
            int(mj_model.geom_bodyid[g]),
            jnp.asarray(local_pos, dtype) if np.any(local_pos != 0) else None,
            None if np.array_equal(local_mat, np.eye(3)) else jnp.asarray(local_mat, dtype),
        )
    return frames


def _pose(frame: tuple, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """World (pos (3,), mat (3, 3)) of a geom with ``frame`` from ``_geom_frames``, from its
    body's ``d.xpos`` / ``d.xmat``."""
    body, local_pos, local_mat = frame
    if body == "static":
        return local_pos, local_mat
    pos, mat = d.xpos[body], d.xmat[body]
    if local_pos is not None:
        pos = pos + mat @ local_pos
    if local_mat is not None:
        mat = mat @ local_mat
    return pos, mat


# -- closed-form distances
# --------------------------------------------------------------------------
# Each function takes two batches of geoms of fixed kinds (pos (k, 3), mat (k, 3, 3) row-major as
# MJX stores geom_xmat, size (k, 3)) and returns (k,) signed distances. Sphere: radius size[0].
# Capsule: radius size[0], half-length size[1] along the local z axis. Plane: infinite, normal
# along local z. Ellipsoid: semi-axes size[0:3]. Box, cylinder: see distance_box.


class _Geom(NamedTuple):
    """A batch of k geoms of one kind: pos (k, 3), mat (k, 3, 3) row-major, size (k, 3)."""

    kind: int
    pos: jax.Array
    mat: jax.Array
    size: jax.Array


def _axis(g: _Geom) -> jax.Array:
    """(k, 3) local z axes in world coordinates."""
    return g.mat[:, :, 2]  # local z in world coordinates (column 2 of the rotation matrix)


def _segment(g: _Geom) -> tuple[jax.Array, jax.Array]:
    """(k, 3) end points of the capsules' core segments."""
    half = _axis(g) * g.size[:, 1:2]
    return g.pos - half, g.pos + half


def _norm(x: jax.Array) -> jax.Array:
    """(..., 3) -> (...,) Euclidean norms over the last axis."""
    return jnp.sqrt(jnp.sum(x * x, axis=-1))


def _point_segment(p, s0, s1):
    """(k, 3) closest points to p (k, 3) on segments [s0, s1] (k, 3 each)."""
    d = s1 - s0
    length2 = jnp.sum(d * d, axis=-1, keepdims=True)
    t = jnp.clip(
        jnp.sum((p - s0) * d, axis=-1, keepdims=True) / jnp.where(length2 > 0, length2, 1.0),
        0.0,
        1.0,
    )
    return s0 + t * d


def _segment_segment(p1, q1, p2, q2):
    """Closest points, (k, 3) each, of segments [p1, q1] and [p2, q2] (k, 3 each) (Ericson,
    Real-Time Collision Detection, 5.1.9), robust to parallel and degenerate segments."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = jnp.sum(d1 * d1, -1)
    e = jnp.sum(d2 * d2, -1)
    f = jnp.sum(d2 * r, -1)
    c = jnp.sum(d1 * r, -1)
    b = jnp.sum(d1 * d2, -1)
    eps = 1e-12
    safe_a = jnp.where(a > eps, a, 1.0)
    safe_e = jnp.where(e > eps, e, 1.0)
    denom = a * e - b * b
    s = jnp.where(
        denom > eps * jnp.maximum(a * e, eps),
        jnp.clip((b * f - c * e) / jnp.where(denom > 0, denom, 1.0), 0, 1),
        0.0,
    )
    t = (b * s + f) / safe_e
    # t outside [0, 1]: clamp it and recompute s for the clamped t.
    s = jnp.where(
        t < 0, jnp.clip(-c / safe_a, 0, 1), jnp.where(t > 1, jnp.clip((b - c) / safe_a, 0, 1), s)
    )
    t = jnp.clip(t, 0, 1)
    # Degenerate segments (points): the other parameter comes from the point-segment case.
    s = jnp.where(a > eps, s, 0.0)
    t = jnp.where(e > eps, t, 0.0)
    t = jnp.where((a <= eps) & (e > eps), jnp.clip(f / safe_e, 0, 1), t)
    s = jnp.where((e <= eps) & (a > eps), jnp.clip(-c / safe_a, 0, 1), s)
    return p1 + s[:, None] * d1, p2 + t[:, None] * d2


def _sphere_sphere(a: _Geom, b: _Geom):
    """(k,) signed distances between spheres a and b."""
    return _norm(a.pos - b.pos) - a.size[:, 0] - b.size[:, 0]


def _sphere_capsule(a: _Geom, b: _Geom):
    """(k,) signed distances between spheres a and capsules b."""
    s0, s1 = _segment(b)
    return _norm(a.pos - _point_segment(a.pos, s0, s1)) - a.size[:, 0] - b.size[:, 0]


def _capsule_capsule(a: _Geom, b: _Geom):
    """(k,) signed distances between capsules a and b."""
    pa, pb = _segment_segment(*_segment(a), *_segment(b))
    return _norm(pa - pb) - a.size[:, 0] - b.size[:, 0]


def _plane_height(plane: _Geom, point):
    """(k,) heights of points (k, 3) above the planes along their normals."""
    return jnp.sum((point - plane.pos) * _axis(plane), axis=-1)


def _plane_sphere(a: _Geom, b: _Geom):
    """(k,) signed distances between planes a and spheres b."""
    return _plane_height(a, b.pos) - b.size[:, 0]


def _plane_capsule(a: _Geom, b: _Geom):
    """(k,) signed distances between planes a and capsules b (the lower end point's height)."""
    s0, s1 = _segment(b)
    return jnp.minimum(_plane_height(a, s0), _plane_height(a, s1)) - b.size[:, 0]


def _plane_ellipsoid(a: _Geom, b: _Geom):
    """(k,) signed distances between planes a and ellipsoids b."""
    # Support of the ellipsoid along -n: |diag(size) R^T n| below its centre.
    local_normal = jnp.einsum("kji,kj->ki", b.mat, _axis(a))
    return _plane_height(a, b.pos) - _norm(local_normal * b.size)


def _plane_box(a: _Geom, b: _Geom):
    """(k,) signed distances between planes a and boxes b (the lowest corner's height)."""
    local_normal = jnp.einsum("kji,kj->ki", b.mat, _axis(a))[:, None]
    return _plane_height(a, b.pos) - distance_box.box_half_width(b.size, local_normal)[:, 0]


def _plane_cylinder(a: _Geom, b: _Geom):
    """(k,) signed distances between planes a and cylinders b (the lowest rim point's height)."""
    local_normal = jnp.einsum("kji,kj->ki", b.mat, _axis(a))[:, None]
    return _plane_height(a, b.pos) - distance_box.cylinder_half_width(b.size, local_normal)[:, 0]


_DISTANCE = {
    (_G.mjGEOM_SPHERE, _G.mjGEOM_SPHERE): _sphere_sphere,
    (_G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE): _sphere_capsule,
    (_G.mjGEOM_CAPSULE, _G.mjGEOM_CAPSULE): _capsule_capsule,
    (_G.mjGEOM_PLANE, _G.mjGEOM_SPHERE): _plane_sphere,
    (_G.mjGEOM_PLANE, _G.mjGEOM_CAPSULE): _plane_capsule,
    (_G.mjGEOM_PLANE, _G.mjGEOM_ELLIPSOID): _plane_ellipsoid,
    (_G.mjGEOM_PLANE, _G.mjGEOM_BOX): _plane_box,
    (_G.mjGEOM_PLANE, _G.mjGEOM_CYLINDER): _plane_cylinder,
    (_G.mjGEOM_SPHERE, _G.mjGEOM_BOX): distance_box.sphere_box,
    (_G.mjGEOM_CAPSULE, _G.mjGEOM_BOX): distance_box.capsule_box,
    (_G.mjGEOM_BOX, _G.mjGEOM_BOX): distance_box.box_box,
    (_G.mjGEOM_SPHERE, _G.mjGEOM_CYLINDER): distance_box.sphere_cylinder,
    (_G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER): distance_box.capsule_cylinder,
    (_G.mjGEOM_CYLINDER, _G.mjGEOM_BOX): distance_box.cylinder_box,
    (_G.mjGEOM_CYLINDER, _G.mjGEOM_CYLINDER): distance_box.cylinder_cylinder,
}

PAIR_TYPES = frozenset(frozenset(kinds) for kinds in _DISTANCE)
"""Unordered geom-type pairs with a closed-form signed distance here."""

CONSERVATIVE_PAIR_TYPES = frozenset(
    frozenset(kinds)
    for kinds in [
        (_G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER),
        (_G.mjGEOM_CYLINDER, _G.mjGEOM_BOX),
        (_G.mjGEOM_CYLINDER, _G.mjGEOM_CYLINDER),
    ]
)
"""The pairs of ``PAIR_TYPES`` whose distance is a lower bound (``distance_box``), not exact."""


def _grouped(spec: GeomPairs):
    """Pairs grouped by (kind_a, kind_b) in ``_DISTANCE`` order of the kinds: {kinds: (geoms a,
    geoms b, positions of these pairs in the robot-major pair order)}. Host-side, static numpy
    indices."""
    groups: dict[tuple, tuple[list, list, list]] = {}
    types = dict(zip(spec.robot_geoms, spec.robot_types)) | dict(
        zip(spec.obstacle_geoms, spec.obstacle_types)
    )
    robot_major = ((r, o) for r in spec.robot_geoms for o in spec.obstacle_geoms)
    for index, (r, o) in enumerate(robot_major):
        kr, ko = _G(types[r]), _G(types[o])
        (first, kf), (second, ks) = (
            ((r, kr), (o, ko)) if (kr, ko) in _DISTANCE else ((o, ko), (r, kr))
        )
        ga, gb, idx = groups.setdefault((kf, ks), ([], [], []))
        ga.append(first)
        gb.append(second)
        idx.append(index)
    return groups
