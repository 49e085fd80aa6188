"""Obstacle selection and validation for hard feasibility: which robot geoms are checked
against which obstacle geoms, and the scene the rollout steps.

A task names its obstacle geoms and its robot body; ``resolve_obstacles`` checks them once, on
the host, and returns an ``ObstacleSpec``; ``prepare_collision_model`` returns the copy of the
scene that the rollout, the MJX plant and the C MuJoCo plant all step (``Task.mj_model``).

Contacts in that copy: every robot-obstacle pair is excluded (contype/conaffinity bits), every
other contact is kept as the MJCF defines it, so floors, pushed objects, joint limits and
equality constraints act as they do in the original scene, and so do contacts between an
obstacle and a non-robot object (a pushed box stops at a post). The robot never feels an
obstacle's contact force, on purpose: a robot-obstacle penetration makes the sample infeasible
by the exact distance anyway (its weight is zero, eq. weight_sample), so such a force could only
change the states after it, in a sample no weight uses; with a geom margin in the MJCF it would
even push feasible samples before they touch. Excluding it also spares MJX those contacts
(slow for cylinders, missing for cylinder-box). Where the MJCF disables constraints, no contact
could act, and contacts are switched off as well (no collision pass at all).

The signed distances themselves are computed in closed form by ``mjx_mppi.tasks._distance``
(``make_min_distance``, ``make_pair_distances``) for the geom-type pairs in ``EXACT_PAIRS`` and
``CONSERVATIVE_PAIRS``; ``host_clearance`` measures the same distances on the host with
C MuJoCo's ``mj_geomDistance``. ``mjx_mppi.tasks._distance`` is the lower layer.
"""

from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_mppi._errors import TaskError
from mjx_mppi.tasks import _distance as distance

_G = mujoco.mjtGeom

CONSERVATIVE_PAIRS = distance.CONSERVATIVE_PAIR_TYPES
"""Unordered geom-type pairs (capsule-cylinder, cylinder-box, cylinder-cylinder) whose
closed-form distance is a lower bound of the true signed distance: never larger than
``mj_geomDistance``, so a penetrating state is never called feasible; equal to it when the geoms
are apart (within 1.1e-5 m in float32, 99 % within 1e-5 m), deeper in some
penetrations (docs/obstacles.md, tests/test_collision_box.py)."""

EXACT_PAIRS = distance.PAIR_TYPES - CONSERVATIVE_PAIRS
"""Unordered geom-type pairs with an exact closed-form signed distance: sphere, capsule, box vs
sphere, capsule, box, plane; cylinder vs sphere and plane; ellipsoid vs plane. Equal to
C MuJoCo's ``mj_geomDistance`` at every separation and penetration, except capsule-box in
penetration, where MuJoCo's capsule-box routine reports a shallower depth and this one the true
depth (tests/test_collision_box.py)."""

# contype/conaffinity bits prepare_collision_model may use: bit 31, the sign of the int32
# field, is left alone.
_CONTACT_BITS = 31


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
    of its geoms is also selected as an obstacle, when an obstacle is rigidly attached to the
    robot, when a robot/obstacle type pair is in neither ``EXACT_PAIRS`` nor
    ``CONSERVATIVE_PAIRS``, or when ``prepare_collision_model`` could not exclude the
    robot-obstacle contacts: an explicit ``<pair>`` of a robot and an obstacle geom in a scene
    with constraints on, or too few spare contype/conaffinity bits.
    """
    _check_fields(names, prefixes, margin)
    geom_names = [mj_model.geom(i).name for i in range(mj_model.ngeom)]
    selected_by = _select_obstacles(mj_model, names, prefixes, geom_names)
    robot = _robot_geoms(mj_model, body, selected_by, geom_names)
    _check_obstacles_against_robot(mj_model, robot, selected_by, geom_names)
    _check_contacts_can_be_excluded(mj_model, robot, selected_by, geom_names)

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
            "obstacles: got no geom names and no prefixes; list the obstacle geoms in "
            "obstacles.geoms "
            "or obstacles.prefixes, or leave the task without obstacles"
        )
    if not (math.isfinite(margin) and margin >= 0):
        raise TaskError(
            f"obstacles.margin: must be a finite clearance >= 0 in metres, got {margin!r}"
        )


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
                f"obstacles.geoms: no geom named {name!r} in the "
                f"model{_did_you_mean(name, geom_names)}; "
                "use the name of a <geom> in the MJCF"
            )
        selected_by.setdefault(geom, "obstacles.geoms")
    for prefix in prefixes:
        if not prefix:
            raise TaskError(
                "obstacles.prefixes: got the empty prefix '', which matches every geom including "
                "the "
                "robot's; use a prefix shared by the obstacle geoms only, e.g. 'pillar_'"
            )
        matched = [geom for geom, name in enumerate(geom_names) if name.startswith(prefix)]
        if not matched:
            raise TaskError(
                "obstacles.prefixes: no geom name starts with "
                f"{prefix!r}{_did_you_mean(prefix, geom_names)}; "
                "fix the prefix or name the obstacle geoms in the MJCF with it"
            )
        for geom in matched:
            selected_by.setdefault(geom, "obstacles.prefixes")
    return selected_by


def _check_contacts_can_be_excluded(
    mj_model: mujoco.MjModel, robot: list[int], obstacles: dict[int, str], geom_names: list[str]
) -> None:
    """``TaskError`` where ``prepare_collision_model`` cannot exclude every robot-obstacle
    contact: an explicit ``<pair>`` of a robot and an obstacle geom (it bypasses the contype
    filter) while constraints are on, or more contact bits in use than it can split."""
    constraints_on = not mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    robot_set = set(robot)
    for i in range(mj_model.npair) if constraints_on else ():
        g1, g2 = int(mj_model.pair_geom1[i]), int(mj_model.pair_geom2[i])
        if {g1, g2} & robot_set and {g1, g2} & set(obstacles):
            raise TaskError(
                f"model: the <pair> of geoms {_geom_label(g1, geom_names)} and "
                f"{_geom_label(g2, geom_names)} "
                "makes a robot-obstacle contact, whose force would push the robot out of an "
                "obstacle that the "
                "task treats as a hard constraint (a penetrating sample is infeasible by "
                "distance); remove "
                "that <pair> from the MJCF's <contact>"
            )
    used, shared = (
        _used_contact_bits(mj_model),
        _shared_contact_bits(mj_model, robot, list(obstacles)),
    )
    if len(used) + 2 * len(shared) > _CONTACT_BITS:
        raise TaskError(
            f"model: the geoms use {len(used)} distinct contype/conaffinity bits, {len(shared)} of "
            "them between "
            "robot and obstacle geoms; excluding those contacts needs two spare bits for each of "
            "these, "
            f"more than the {_CONTACT_BITS} usable; give the geoms fewer distinct "
            "contype/conaffinity bits"
        )


def _used_contact_bits(mj_model: mujoco.MjModel) -> list[int]:
    """The contype/conaffinity bits set on any geom, ascending."""
    bits = np.bitwise_or.reduce(
        (mj_model.geom_contype | mj_model.geom_conaffinity).astype(np.int64)
    )
    return [bit for bit in range(32) if int(bits) >> bit & 1]


def _shared_contact_bits(
    mj_model: mujoco.MjModel, robot: Sequence[int], obstacles: Sequence[int]
) -> list[int]:
    """The bits through which some robot geom and some obstacle geom pass MuJoCo's contact
    filter (one's contype meets the other's conaffinity), ascending."""
    contype, conaffinity = (
        mj_model.geom_contype.astype(np.int64),
        mj_model.geom_conaffinity.astype(np.int64),
    )

    def any_bits(values, geoms):
        return int(np.bitwise_or.reduce(values[list(geoms)])) if len(geoms) else 0

    shared = (any_bits(contype, robot) & any_bits(conaffinity, obstacles)) | (
        any_bits(contype, obstacles) & any_bits(conaffinity, robot)
    )
    return [bit for bit in range(32) if shared >> bit & 1]


def _check_obstacles_against_robot(
    mj_model: mujoco.MjModel, robot: list[int], selected_by: dict[int, str], geom_names: list[str]
) -> None:
    """``TaskError`` if an obstacle is welded to the robot, or a robot x obstacle geom-type pair
    has no closed-form distance; obstacles in id order, each against every robot geom."""
    robot_body_name = mj_model.body(int(mj_model.geom_bodyid[robot[0]])).name
    weld = mj_model.body_weldid[mj_model.geom_bodyid]
    robot_welds = {int(weld[geom]) for geom in robot}
    for geom, field in sorted(selected_by.items()):
        if int(weld[geom]) in robot_welds:
            raise TaskError(
                f"{field}: obstacle geom {_geom_label(geom, geom_names)} is rigidly attached to "
                "the robot "
                f"(body {robot_body_name!r}), so its distance to the robot never changes; select "
                "only "
                "geoms that are not part of the robot"
            )
        for robot_geom in robot:
            pair = frozenset((_G(mj_model.geom_type[robot_geom]), _G(mj_model.geom_type[geom])))
            if pair not in distance.PAIR_TYPES:
                raise TaskError(
                    f"{field}: robot geom {_geom_label(robot_geom, geom_names)} "
                    f"({_type_name(mj_model.geom_type[robot_geom])}) vs obstacle geom "
                    f"{_geom_label(geom, geom_names)} ({_type_name(mj_model.geom_type[geom])}) is "
                    "not a pair "
                    f"with a closed-form distance here: {_why_unsupported(pair)}. Supported pairs: "
                    "sphere, capsule, "
                    "box or cylinder vs sphere, capsule, box, cylinder or plane, and ellipsoid vs "
                    "plane; model "
                    "the robot and the obstacles with these primitives"
                )


def prepare_collision_model(mj_model: mujoco.MjModel, spec: ObstacleSpec) -> mujoco.MjModel:
    """A copy of ``mj_model`` for rolling out a task with obstacles: every robot-obstacle contact
    excluded, every other contact kept (module docstring: why the robot must not feel an
    obstacle's force); with constraints disabled in the MJCF, contacts switched off altogether.

    Geometry and dynamics are kept. The exclusion is in the contype/conaffinity bits, which C
    MuJoCo and MJX both filter by: each bit b through which a robot and an obstacle geom pass
    the filter gets two spare bits, b_robot and b_obstacle; a robot geom's contype bit b moves
    to b_robot, an obstacle's to b_obstacle; a geom of neither keeps its contype and accepts
    (conaffinity) b_robot and b_obstacle where it accepted b; a robot geom accepts b and
    b_robot where it accepted b, an obstacle b and b_obstacle. Every pair then collides exactly
    as before except robot-obstacle pairs, which never do; so MJX builds no contact for them
    (and needs no collision function for their types). Preparing a prepared model changes
    nothing (no bit is shared any more). ``resolve_obstacles`` has checked that no explicit
    ``<pair>`` bypasses this and that the spare bits exist. ``distance.make_min_distance``
    computes the robot x obstacle distances in closed form from the body poses; C MuJoCo's
    ``mj_geomDistance`` ignores the filter, so host code can still measure distances on this
    model.
    """
    model = copy.deepcopy(mj_model)
    contype, conaffinity = (
        model.geom_contype.astype(np.int64),
        model.geom_conaffinity.astype(np.int64),
    )
    robot = np.isin(np.arange(model.ngeom), spec.robot_geoms)
    obstacle = np.isin(np.arange(model.ngeom), spec.obstacle_geoms)
    spare = iter(sorted(set(range(_CONTACT_BITS)) - set(_used_contact_bits(model))))
    new_contype, new_conaffinity = contype.copy(), conaffinity.copy()
    for bit in _shared_contact_bits(model, spec.robot_geoms, spec.obstacle_geoms):
        robot_bit, obstacle_bit = 1 << next(spare), 1 << next(spare)
        gives, accepts = (contype >> bit & 1).astype(bool), (conaffinity >> bit & 1).astype(bool)
        new_contype &= np.where(robot | obstacle, ~(1 << bit), -1)
        new_contype |= np.where(gives & robot, robot_bit, 0) | np.where(
            gives & obstacle, obstacle_bit, 0
        )
        new_conaffinity |= np.where(accepts & ~obstacle, robot_bit, 0) | np.where(
            accepts & ~robot, obstacle_bit, 0
        )
    model.geom_contype[:], model.geom_conaffinity[:] = new_contype, new_conaffinity
    if model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT:
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return model


def pairs(spec: ObstacleSpec) -> list[tuple[int, int]]:
    """The (robot geom, obstacle geom) pairs, robot-major: the order of the (P,) output of
    ``distance.make_pair_distances``."""
    return [(r, o) for r in spec.robot_geoms for o in spec.obstacle_geoms]


def _robot_geoms(
    mj_model: mujoco.MjModel, body: str | None, obstacles: dict[int, str], geom_names: list[str]
) -> list[int]:
    """Sorted ids of the robot's collidable geoms; ``TaskError`` if there are none or one is an
    obstacle."""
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
        if in_robot[mj_model.geom_bodyid[g]]
        and collidable[g]
        and (body is not None or g not in obstacles)
    ]
    if not robot:
        raise TaskError(
            f"body: {where} have no collidable geom (geoms with contype = conaffinity = 0 are "
            "visual "
            f"only), got body = {body!r}; give the robot a sphere or capsule geom that collides, "
            "or name "
            "the robot's body"
        )
    for g in robot:
        if g in obstacles:
            raise TaskError(
                f"{obstacles[g]}: geom {_geom_label(g, geom_names)} is both an obstacle and part "
                "of "
                f"{where} (the robot); select only geoms that are not part of the robot"
            )
    return robot


def _why_unsupported(pair: frozenset) -> str:
    """Why a geom-type pair outside ``distance.PAIR_TYPES`` is not supported, for the error
    message."""
    if pair & {_G.mjGEOM_MESH, _G.mjGEOM_HFIELD, _G.mjGEOM_SDF}:
        return (
            "meshes, height fields and SDF geoms need an iterative convex search, which MJX "
            "gets wrong when the geoms are apart (errors of centimetres to 1 m) and which is "
            "slow"
        )
    if _G.mjGEOM_ELLIPSOID in pair:
        return "ellipsoids have a closed-form distance only to planes"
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
    return math.inf if spec is None else closest_pair(model, data, spec)[0]


def closest_pair(
    model: mujoco.MjModel, data: mujoco.MjData, spec: ObstacleSpec
) -> tuple[float, int, int]:
    """(smallest signed distance, robot geom, obstacle geom) of the closest pair in C MuJoCo
    (``mj_geomDistance``, capped at 1e3), for the kinematics in ``data``."""
    fromto = np.zeros(6)
    return min(
        (mujoco.mj_geomDistance(model, data, g1, g2, 1e3, fromto), g1, g2)
        for g1 in spec.robot_geoms
        for g2 in spec.obstacle_geoms
    )
