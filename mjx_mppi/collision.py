"""Obstacle selection and validation for hard feasibility: which robot geoms are checked
against which obstacle geoms, and the scene the rollout steps.

A task names its obstacle geoms and its robot body; ``resolve_obstacles`` checks them once, on
the host, and returns an ``ObstacleSpec``; ``prepare_collision_model`` returns a copy of the
scene with contacts off, so ``mjx.step`` runs no collision pass at all (constraints are off
too: no contact could act). The signed distances themselves are computed in closed form by
``mjx_mppi.distance`` (``make_min_distance``, ``make_pair_distances``) for the geom-type pairs
in ``EXACT_PAIRS``; ``host_clearance`` measures the same distances on the host with C MuJoCo's
``mj_geomDistance``. ``mjx_mppi.distance`` is the lower layer: it imports no module of the
package, and this module imports it only to check that ``EXACT_PAIRS`` is its ``PAIR_TYPES``.
"""

from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_mppi import distance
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
"""Unordered geom-type pairs with a closed-form signed distance (``mjx_mppi.distance``), equal to
C MuJoCo's ``mj_geomDistance`` at every separation and penetration (tests/test_collision.py)."""
assert distance.PAIR_TYPES == EXACT_PAIRS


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

    Raises ``TaskError`` naming the field (``obstacles``, ``obstacles.geoms``,
    ``obstacles.prefixes``, ``obstacles.margin``, ``body``, ``model``) when there are neither
    names nor prefixes, when the margin is not a finite number >= 0, when a name, prefix or
    body matches nothing, when a prefix is empty, when the robot has no collidable geom or one
    of its geoms is also selected as an obstacle, when the model has constraints enabled
    (contact forces would hide infeasible states; the MJCF must disable them), when an
    obstacle is rigidly attached to the robot, or when a robot/obstacle type pair is not in
    ``EXACT_PAIRS``. Explicit ``<pair>`` elements are accepted: ``prepare_collision_model``
    switches contacts off, so they change no distance.
    """
    _check_fields(names, prefixes, margin)
    geom_names = [mj_model.geom(i).name for i in range(mj_model.ngeom)]
    selected_by = _select_obstacles(mj_model, names, prefixes, geom_names)
    robot = _robot_geoms(mj_model, body, selected_by, geom_names)
    _check_constraints_off(mj_model)
    _check_obstacles_against_robot(mj_model, robot, selected_by, geom_names)

    obstacle_geoms = tuple(sorted(selected_by))
    return ObstacleSpec(
        robot_geoms=tuple(robot),
        obstacle_geoms=obstacle_geoms,
        margin=float(margin),
        robot_types=tuple(int(mj_model.geom_type[g]) for g in robot),
        obstacle_types=tuple(int(mj_model.geom_type[g]) for g in obstacle_geoms),
    )


def _check_fields(names: Sequence[str], prefixes: Sequence[str], margin: float) -> None:
    """``TaskError`` if there are neither names nor prefixes, or the margin is not finite >= 0."""
    if not names and not prefixes:
        raise TaskError(
            "obstacles: got no geom names and no prefixes; list the obstacle geoms in obstacles.geoms "
            "or obstacles.prefixes, or leave the task without obstacles"
        )
    if not (math.isfinite(margin) and margin >= 0):
        raise TaskError(f"obstacles.margin: must be a finite clearance >= 0 in metres, got {margin!r}")


def _select_obstacles(
    mj_model: mujoco.MjModel, names: Sequence[str], prefixes: Sequence[str], geom_names: list[str]
) -> dict[int, str]:
    """{obstacle geom id: the field that selected it first}; ``TaskError`` if a name or a
    prefix matches no geom, or a prefix is empty."""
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
    return selected_by


def _check_constraints_off(mj_model: mujoco.MjModel) -> None:
    """``TaskError`` unless the model disables constraints (so no contact force can act)."""
    if not mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT:
        raise TaskError(
            "model: obstacles need a scene with constraints disabled; with them on, contact forces "
            "would push the robot out of obstacles and hide infeasible states, and turning them off "
            "here would silently drop joint limits and equality constraints. Add "
            '<option><flag constraint="disable"/></option> to the MJCF (use state bounds instead of '
            "joint limits)"
        )


def _check_obstacles_against_robot(
    mj_model: mujoco.MjModel, robot: list[int], selected_by: dict[int, str], geom_names: list[str]
) -> None:
    """``TaskError`` if an obstacle is welded to the robot, or a robot x obstacle geom-type pair
    is not in ``EXACT_PAIRS``; obstacles in id order, each against every robot geom."""
    robot_body_name = mj_model.body(int(mj_model.geom_bodyid[robot[0]])).name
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


def prepare_collision_model(mj_model: mujoco.MjModel, spec: ObstacleSpec) -> mujoco.MjModel:
    """A copy of ``mj_model`` for rolling out a task with obstacles: contacts switched off.

    Geometry and dynamics are kept. Constraints are off (checked by ``resolve_obstacles``), so
    a contact could never act; with contacts off too, ``mjx.step`` runs no collision detection
    at all, and ``distance.make_min_distance`` computes the robot x obstacle distances in
    closed form from the body poses instead (docs/BENCHMARKS.md, "Measurements behind design
    choices"). C MuJoCo's ``mj_geomDistance`` ignores the flag, so host code can still measure
    distances on this model.
    """
    model = copy.deepcopy(mj_model)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return model


def pairs(spec: ObstacleSpec) -> list[tuple[int, int]]:
    """The (robot geom, obstacle geom) pairs, robot-major: the order of the (P,) output of
    ``distance.make_pair_distances``."""
    return [(r, o) for r in spec.robot_geoms for o in spec.obstacle_geoms]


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
    """Why a geom-type pair outside ``EXACT_PAIRS`` is not supported, for the error message."""
    if pair & {_G.mjGEOM_BOX, _G.mjGEOM_MESH, _G.mjGEOM_CYLINDER, _G.mjGEOM_ELLIPSOID}:
        return "distances to boxes, cylinders, meshes and ellipsoids (except ellipsoid-plane) need an iterative convex search, which MJX gets wrong when the geoms are apart (errors of centimetres to 1 m) and which is slow"
    return "it has no closed-form distance"


def _type_name(geom_type: int) -> str:
    """``mjtGeom`` value -> its MJCF type name, e.g. ``capsule``."""
    return _G(geom_type).name.removeprefix("mjGEOM_").lower()


def _geom_label(geom: int, geom_names: list[str]) -> str:
    """A geom for messages: its quoted name, or its id when it has none."""
    return repr(geom_names[geom]) if geom_names[geom] else f"#{geom} (unnamed)"


def _did_you_mean(name: str, candidates: list[str]) -> str:
    """`` (did you mean ...?)`` with up to 3 close matches among ``candidates``, else ``''``."""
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
