"""Robot-obstacle signed distances for hard feasibility, in closed form from MJX kinematics.

A task names its obstacle geoms and its robot body; ``resolve_obstacles`` checks them once, on
the host, and ``prepare_collision_model`` returns a copy of the scene with contacts off, so
``mjx.step`` runs no collision pass at all (constraints are off too: no contact could act).
``make_min_distance(mj_model, spec)`` returns a traceable function that computes the smallest
robot x obstacle signed distance from the body poses in an ``mjx.Data``: closed-form
distances for the geom-type pairs in ``EXACT_PAIRS`` (sphere, capsule, plane, ellipsoid-plane),
the same numbers C MuJoCo's ``mj_geomDistance`` reports (tests/test_collision.py: within
5e-5 m in float32, penetrations and parallel capsules included).

Why not MJX's own collision pass (which this module used before): MJX collides every
candidate pair with full contact frames and poses every geom, and the rollout only needs one
number per state. Measured on the Dubins car (10 pillars, N = 1024, T = 20, 2-core CPU): the
collision pass and the geom poses were ~40% of the rollout (41 -> 26 ms without them; the
closed form here adds ~1-3 ms). Geoms of static bodies (welded to the world, not mocap) are
posed once on the host; only the moving geoms are posed per state, from their body's pose.

The pose convention: ``mjx.step`` with Euler, implicit or implicitfast runs kinematics before
integrating, so after a step the body poses describe the state *before* it, and the last state
of a rollout needs its own ``mjx.kinematics`` pass. (RK4 leaves the poses of its last stage,
which is neither state: there every state needs its own pass.) In a rollout's scan body
(states 1..T need distances; state 0 is the start)::

    min_distance = collision.make_min_distance(mj_model, spec)

    def step(data, ctrl):
        data = mjx.step(model, data.replace(ctrl=ctrl))
        return data, min_distance(data)                  # distance of the state before the step

    final, dist = jax.lax.scan(step, data0, controls)     # dist[t]: state t, t = 0..T-1
    last = min_distance(mjx.kinematics(model, final))
    dist = jnp.concatenate([dist[1:], last[None]])         # (T,): states 1..T
"""

from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_mppi.errors import TaskError

_G = mujoco.mjtGeom

EXACT_PAIRS = frozenset(
    frozenset(pair)
    for pair in [
        (_G.mjGEOM_SPHERE, _G.mjGEOM_SPHERE),
        (_G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE),
        (_G.mjGEOM_CAPSULE, _G.mjGEOM_CAPSULE),
        (_G.mjGEOM_PLANE, _G.mjGEOM_SPHERE),
        (_G.mjGEOM_PLANE, _G.mjGEOM_CAPSULE),
        (_G.mjGEOM_PLANE, _G.mjGEOM_ELLIPSOID),
    ]
)
"""Unordered geom-type pairs with a closed-form signed distance here (``_DISTANCE``), equal to
C MuJoCo's ``mj_geomDistance`` at every separation and penetration (tests/test_collision.py)."""


class ObstacleSpec(NamedTuple):
    """Which geoms are checked against which, and the clearance a state needs.

    robot_geoms: ids of the robot's collidable geoms, sorted.
    obstacle_geoms: ids of the obstacle geoms, sorted (never empty).
    margin: a state is feasible when ``min_distance >= margin`` (metres, >= 0).
    robot_types, obstacle_types: the ``mjtGeom`` type of each geom, in the same order (which
    closed-form distance each pair uses).
    """

    robot_geoms: tuple[int, ...]
    obstacle_geoms: tuple[int, ...]
    margin: float
    robot_types: tuple[int, ...]
    obstacle_types: tuple[int, ...]


def resolve_obstacles(
    mj_model: mujoco.MjModel,
    body: str | None,
    names: Sequence[str],
    prefixes: Sequence[str],
    margin: float = 0.0,
) -> ObstacleSpec:
    """Resolve a task's obstacle fields against its model.

    Obstacles are the geoms named in ``names`` plus every geom whose name starts with one of
    ``prefixes``. The robot is every collidable geom (contype or conaffinity non-zero; zero-zero
    geoms are MuJoCo's visual-only convention) of ``body`` and its descendants, or, with
    ``body=None``, of every body that can move (not welded to the world), obstacles excepted.

    Raises ``TaskError`` naming the field (``obstacles.geoms``, ``obstacles.prefixes``,
    ``obstacles.margin``, ``body``, ``model``) when a name, prefix or body matches nothing,
    when the robot has no collidable geom, when an obstacle is rigidly attached to the robot,
    when a robot/obstacle type pair is not in ``EXACT_PAIRS``, or when the model cannot
    report distances without forces (constraints enabled, explicit ``<pair>`` elements).
    """
    if not names and not prefixes:
        raise TaskError(
            "obstacles: got no geom names and no prefixes; list the obstacle geoms in obstacles.geoms "
            "or obstacles.prefixes, or leave the task without obstacles"
        )
    if not (math.isfinite(margin) and margin >= 0):
        raise TaskError(f"obstacles.margin: must be a finite clearance >= 0 in metres, got {margin!r}")
    geom_names = [mj_model.geom(i).name for i in range(mj_model.ngeom)]

    selected_by: dict[int, str] = {}
    for name in names:
        geom = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if geom < 0:
            raise TaskError(
                f"obstacles.geoms: no geom named {name!r} in the model{_did_you_mean(name, geom_names)}; "
                "use the name of a <geom> in the MJCF"
            )
        selected_by.setdefault(geom, "obstacles.geoms")
    for prefix in prefixes:
        if not prefix:
            raise TaskError(
                "obstacles.prefixes: got the empty prefix '', which matches every geom including the "
                "robot's; use a prefix shared by the obstacle geoms only, e.g. 'pillar_'"
            )
        matched = [geom for geom, name in enumerate(geom_names) if name.startswith(prefix)]
        if not matched:
            raise TaskError(
                f"obstacles.prefixes: no geom name starts with {prefix!r}{_did_you_mean(prefix, geom_names)}; "
                "fix the prefix or name the obstacle geoms in the MJCF with it"
            )
        for geom in matched:
            selected_by.setdefault(geom, "obstacles.prefixes")

    robot = _robot_geoms(mj_model, body, selected_by, geom_names)
    robot_body_name = mj_model.body(int(mj_model.geom_bodyid[robot[0]])).name

    if not mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT:
        raise TaskError(
            "model: obstacles need a scene with constraints disabled; with them on, contact forces "
            "would push the robot out of obstacles and hide infeasible states, and turning them off "
            "here would silently drop joint limits and equality constraints. Add "
            '<option><flag constraint="disable"/></option> to the MJCF (use state bounds instead of '
            "joint limits)"
        )
    weld = mj_model.body_weldid[mj_model.geom_bodyid]
    robot_welds = {int(weld[geom]) for geom in robot}
    for geom, field in sorted(selected_by.items()):
        if int(weld[geom]) in robot_welds:
            raise TaskError(
                f"{field}: obstacle geom {_geom_label(geom, geom_names)} is rigidly attached to the robot "
                f"(body {robot_body_name!r}), so its distance to the robot never changes; select only "
                "geoms that are not part of the robot"
            )
        for robot_geom in robot:
            pair = frozenset((_G(mj_model.geom_type[robot_geom]), _G(mj_model.geom_type[geom])))
            if pair not in EXACT_PAIRS:
                raise TaskError(
                    f"{field}: robot geom {_geom_label(robot_geom, geom_names)} "
                    f"({_type_name(mj_model.geom_type[robot_geom])}) vs obstacle geom "
                    f"{_geom_label(geom, geom_names)} ({_type_name(mj_model.geom_type[geom])}) is not a pair "
                    f"with an exact distance here: {_why_inexact(pair)}. Supported pairs: sphere or capsule vs "
                    "sphere, capsule or plane, and ellipsoid vs plane; model the robot with spheres and "
                    "capsules and the obstacles with capsules (a vertical capsule per pillar, a row of "
                    "capsules for a wall), spheres or planes"
                )

    obstacle_geoms = tuple(sorted(selected_by))
    return ObstacleSpec(
        robot_geoms=tuple(robot),
        obstacle_geoms=obstacle_geoms,
        margin=float(margin),
        robot_types=tuple(int(mj_model.geom_type[g]) for g in robot),
        obstacle_types=tuple(int(mj_model.geom_type[g]) for g in obstacle_geoms),
    )


def prepare_collision_model(mj_model: mujoco.MjModel, spec: ObstacleSpec) -> mujoco.MjModel:
    """A copy of ``mj_model`` for rolling out a task with obstacles: contacts switched off.

    Geometry and dynamics are kept. Constraints are off (checked by ``resolve_obstacles``), so
    a contact could never act; with contacts off too, ``mjx.step`` runs no collision detection
    at all, and ``min_distance`` computes the robot x obstacle distances in closed form from
    the geom poses instead. Measured on the Dubins car (10 pillars, N = 1024, 2-core CPU): the
    MJX collision pass was ~40% of a rollout. C MuJoCo's ``mj_geomDistance`` ignores the flag,
    so host code can still measure distances on this model.
    """
    model = copy.deepcopy(mj_model)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return model


def make_pair_distances(mj_model: mujoco.MjModel, spec: ObstacleSpec) -> Callable[[mjx.Data], jax.Array]:
    """``distances(data) -> (len(robot_geoms) * len(obstacle_geoms),)``: the signed distance
    of every robot x obstacle geom pair (metres, negative when penetrating), in ``pairs(spec)``
    order, for the geom poses in ``data``.

    Poses come from the bodies' ``data.xpos`` / ``data.xmat``: run ``mjx.kinematics`` first if
    qpos changed (after ``mjx.step`` with Euler or implicit integrators they describe the state
    *before* the step). Only the geoms named in ``spec`` are posed, each from its body's pose and
    its local offset: MJX's kinematics poses every geom, which measured as a third of a Dubins
    rollout on the CPU when the step needs no geom pose itself. Geoms of static bodies (welded
    to the world, not mocap) are constants, posed once here on the host with C MuJoCo's
    kinematics; sizes come from ``mj_model``. Closed form for every pair in ``EXACT_PAIRS``: the
    distance C MuJoCo's ``mj_geomDistance`` reports (tests/test_collision.py). Traceable, no
    host sync; vmap it for a batch.
    """
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    dtype = jnp.result_type(float)

    groups = []
    order = []
    for kinds, (geoms_a, geoms_b, index) in _grouped(spec).items():
        sizes = tuple(jnp.asarray(mj_model.geom_size[geoms], dtype) for geoms in (geoms_a, geoms_b))
        groups.append((kinds, (geoms_a, geoms_b), sizes))
        order.extend(index)
    inverse = np.argsort(np.asarray(order))

    # Host-side, once per geom: a constant world pose (static body) or the body id and the
    # geom's local frame, None where it is the identity (no multiply is traced for it).
    frames = {}
    for g in dict.fromkeys(spec.robot_geoms + spec.obstacle_geoms):
        if mj_model.body_weldid[mj_model.geom_bodyid[g]] == 0:
            frames[g] = ("static", jnp.asarray(data.geom_xpos[g], dtype), jnp.asarray(data.geom_xmat[g].reshape(3, 3), dtype))
            continue
        local_mat = np.zeros(9)
        mujoco.mju_quat2Mat(local_mat, mj_model.geom_quat[g])
        local_mat = local_mat.reshape(3, 3)
        local_pos = np.asarray(mj_model.geom_pos[g], np.float64)
        frames[g] = (int(mj_model.geom_bodyid[g]),
                     jnp.asarray(local_pos, dtype) if np.any(local_pos != 0) else None,
                     None if np.array_equal(local_mat, np.eye(3)) else jnp.asarray(local_mat, dtype))

    def pose(d, g):
        body, local_pos, local_mat = frames[g]
        if body == "static":
            return local_pos, local_mat
        pos, mat = d.xpos[body], d.xmat[body]
        if local_pos is not None:
            pos = pos + mat @ local_pos
        if local_mat is not None:
            mat = mat @ local_mat
        return pos, mat

    def distances(d: mjx.Data) -> jax.Array:
        posed = {g: pose(d, g) for g in frames}  # each geom once, whatever groups it is in
        out = []
        for kinds, geoms, sizes in groups:
            a, b = (
                _Geom(kind, jnp.stack([posed[x][0] for x in g]), jnp.stack([posed[x][1] for x in g]), size)
                for kind, g, size in zip(kinds, geoms, sizes)
            )
            out.append(_DISTANCE[kinds](a, b))
        dist = jnp.concatenate(out)
        return dist if np.array_equal(inverse, np.arange(inverse.size)) else dist[inverse]

    return distances


def make_min_distance(mj_model: mujoco.MjModel, spec: ObstacleSpec) -> Callable[[mjx.Data], jax.Array]:
    """``min_distance(data) -> ()``: the smallest robot-obstacle signed distance, the minimum
    of ``make_pair_distances``' output (see there)."""
    distances = make_pair_distances(mj_model, spec)
    return lambda d: jnp.min(distances(d))


def pairs(spec: ObstacleSpec) -> list[tuple[int, int]]:
    """The (robot geom, obstacle geom) pairs, in the order of ``make_pair_distances``."""
    return [(r, o) for r in spec.robot_geoms for o in spec.obstacle_geoms]


# -- closed-form distances --------------------------------------------------------------------------
# Each function takes two batches of geoms of fixed kinds (pos (k, 3), mat (k, 3, 3) row-major as
# MJX stores geom_xmat, size (k, 3)) and returns (k,) signed distances. Sphere: radius size[0].
# Capsule: radius size[0], half-length size[1] along the local z axis. Plane: infinite, normal
# along local z. Ellipsoid: semi-axes size[0:3].


class _Geom(NamedTuple):
    kind: int
    pos: jax.Array
    mat: jax.Array
    size: jax.Array


def _axis(g: _Geom) -> jax.Array:
    return g.mat[:, :, 2]  # local z in world coordinates (column 2 of the rotation matrix)


def _segment(g: _Geom) -> tuple[jax.Array, jax.Array]:
    half = _axis(g) * g.size[:, 1:2]
    return g.pos - half, g.pos + half


def _norm(x: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.sum(x * x, axis=-1))


def _point_segment(p, s0, s1):
    """Closest point to p on segment [s0, s1] (batched)."""
    d = s1 - s0
    length2 = jnp.sum(d * d, axis=-1, keepdims=True)
    t = jnp.clip(jnp.sum((p - s0) * d, axis=-1, keepdims=True) / jnp.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    return s0 + t * d


def _segment_segment(p1, q1, p2, q2):
    """Closest points of segments [p1, q1] and [p2, q2] (Ericson, Real-Time Collision Detection,
    5.1.9), robust to parallel and degenerate segments."""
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
    s = jnp.where(denom > eps * jnp.maximum(a * e, eps), jnp.clip((b * f - c * e) / jnp.where(denom > 0, denom, 1.0), 0, 1), 0.0)
    t = (b * s + f) / safe_e
    # t outside [0, 1]: clamp it and recompute s for the clamped t.
    s = jnp.where(t < 0, jnp.clip(-c / safe_a, 0, 1), jnp.where(t > 1, jnp.clip((b - c) / safe_a, 0, 1), s))
    t = jnp.clip(t, 0, 1)
    # Degenerate segments (points): the other parameter comes from the point-segment case.
    s = jnp.where(a > eps, s, 0.0)
    t = jnp.where(e > eps, t, 0.0)
    t = jnp.where((a <= eps) & (e > eps), jnp.clip(f / safe_e, 0, 1), t)
    s = jnp.where((e <= eps) & (a > eps), jnp.clip(-c / safe_a, 0, 1), s)
    return p1 + s[:, None] * d1, p2 + t[:, None] * d2


def _sphere_sphere(a: _Geom, b: _Geom):
    return _norm(a.pos - b.pos) - a.size[:, 0] - b.size[:, 0]


def _sphere_capsule(a: _Geom, b: _Geom):
    s0, s1 = _segment(b)
    return _norm(a.pos - _point_segment(a.pos, s0, s1)) - a.size[:, 0] - b.size[:, 0]


def _capsule_capsule(a: _Geom, b: _Geom):
    pa, pb = _segment_segment(*_segment(a), *_segment(b))
    return _norm(pa - pb) - a.size[:, 0] - b.size[:, 0]


def _plane_height(plane: _Geom, point):
    return jnp.sum((point - plane.pos) * _axis(plane), axis=-1)


def _plane_sphere(a: _Geom, b: _Geom):
    return _plane_height(a, b.pos) - b.size[:, 0]


def _plane_capsule(a: _Geom, b: _Geom):
    s0, s1 = _segment(b)
    return jnp.minimum(_plane_height(a, s0), _plane_height(a, s1)) - b.size[:, 0]


def _plane_ellipsoid(a: _Geom, b: _Geom):
    # Support of the ellipsoid along -n: |diag(size) R^T n| below its centre.
    local_normal = jnp.einsum("kji,kj->ki", b.mat, _axis(a))
    return _plane_height(a, b.pos) - _norm(local_normal * b.size)


_DISTANCE = {
    (_G.mjGEOM_SPHERE, _G.mjGEOM_SPHERE): _sphere_sphere,
    (_G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE): _sphere_capsule,
    (_G.mjGEOM_CAPSULE, _G.mjGEOM_CAPSULE): _capsule_capsule,
    (_G.mjGEOM_PLANE, _G.mjGEOM_SPHERE): _plane_sphere,
    (_G.mjGEOM_PLANE, _G.mjGEOM_CAPSULE): _plane_capsule,
    (_G.mjGEOM_PLANE, _G.mjGEOM_ELLIPSOID): _plane_ellipsoid,
}
assert {frozenset(k) for k in _DISTANCE} == EXACT_PAIRS


def _grouped(spec: ObstacleSpec):
    """Pairs grouped by (kind_a, kind_b) in ``_DISTANCE`` order of the kinds: {kinds: (geoms a,
    geoms b, positions of these pairs in ``pairs(spec)``)}. Host-side, static numpy indices."""
    groups: dict[tuple, tuple[list, list, list]] = {}
    types = dict(zip(spec.robot_geoms, spec.robot_types)) | dict(zip(spec.obstacle_geoms, spec.obstacle_types))
    for index, (r, o) in enumerate(pairs(spec)):
        kr, ko = _G(types[r]), _G(types[o])
        (first, kf), (second, ks) = ((r, kr), (o, ko)) if (kr, ko) in _DISTANCE else ((o, ko), (r, kr))
        ga, gb, idx = groups.setdefault((kf, ks), ([], [], []))
        ga.append(first)
        gb.append(second)
        idx.append(index)
    return groups


def _robot_geoms(
    mj_model: mujoco.MjModel, body: str | None, obstacles: dict[int, str], geom_names: list[str]
) -> list[int]:
    """Sorted ids of the robot's collidable geoms; ``TaskError`` if there are none or one is an obstacle."""
    if body is None:
        in_robot = [mj_model.body_weldid[b] != 0 for b in range(mj_model.nbody)]
        where = "the bodies that can move"
    else:
        root = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body)
        if root < 0:
            body_names = [mj_model.body(b).name for b in range(mj_model.nbody)]
            raise TaskError(
                f"body: no body named {body!r} in the model{_did_you_mean(body, body_names)}; "
                "use the name of the robot's <body>"
            )
        # Body ids are in depth-first order, so a parent's id is below its children's.
        in_robot = [False] * mj_model.nbody
        for b in range(mj_model.nbody):
            in_robot[b] = b == root or (b > 0 and in_robot[mj_model.body_parentid[b]])
        where = f"body {body!r} and its descendants"
    collidable = (mj_model.geom_contype | mj_model.geom_conaffinity) != 0
    robot = [
        g
        for g in range(mj_model.ngeom)
        if in_robot[mj_model.geom_bodyid[g]] and collidable[g] and (body is not None or g not in obstacles)
    ]
    if not robot:
        raise TaskError(
            f"body: {where} have no collidable geom (geoms with contype = conaffinity = 0 are visual "
            f"only), got body = {body!r}; give the robot a sphere or capsule geom that collides, or name "
            "the robot's body"
        )
    for g in robot:
        if g in obstacles:
            raise TaskError(
                f"{obstacles[g]}: geom {_geom_label(g, geom_names)} is both an obstacle and part of "
                f"{where} (the robot); select only geoms that are not part of the robot"
            )
    return robot


def _why_inexact(pair: frozenset) -> str:
    if pair & {_G.mjGEOM_BOX, _G.mjGEOM_MESH, _G.mjGEOM_CYLINDER, _G.mjGEOM_ELLIPSOID}:
        return "distances to boxes, cylinders, meshes and ellipsoids (except ellipsoid-plane) need an iterative convex search, which MJX gets wrong when the geoms are apart (errors of centimetres to 1 m) and which is slow"
    return "it has no closed-form distance"


def _type_name(geom_type: int) -> str:
    return _G(geom_type).name.removeprefix("mjGEOM_").lower()


def _geom_label(geom: int, geom_names: list[str]) -> str:
    return repr(geom_names[geom]) if geom_names[geom] else f"#{geom} (unnamed)"


def _did_you_mean(name: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(name, [c for c in candidates if c], n=3)
    return f" (did you mean {', '.join(map(repr, close))}?)" if close else ""


def host_clearance(model: mujoco.MjModel, data: mujoco.MjData, spec: ObstacleSpec | None) -> float:
    """Smallest robot-obstacle signed distance in C MuJoCo (``mj_geomDistance``), for the
    kinematics in ``data``; inf without obstacles."""
    if spec is None:
        return math.inf
    fromto = np.zeros(6)
    return min(
        mujoco.mj_geomDistance(model, data, g1, g2, 1e3, fromto) for g1 in spec.robot_geoms for g2 in spec.obstacle_geoms
    )
