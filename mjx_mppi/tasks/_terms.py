"""Named cost terms on sites, bodies and joints, what a rollout traces, and run-time parameters.

A task's cost may name the things a robotics user thinks in (MJPC's and hydrax's manner):

* a **site** or **body** term: ``sum_{t=1..T} |p_t - p*_t|^2_W + |p_T - p*_T|^2_WT`` with p_t the
  world position of the site/body at state t and p* a fixed point (a run-time parameter), the
  position of another site/body (``target_site``/``target_body``, followed as it moves), or a
  mocap body's position (``mocap``, a run-time parameter: moving it moves the goal);
* a **joint** term (any joint type): ``sum_t |q_t (-) q*|^2_W + |qd_t - qd*|^2_Wv`` on the
  joint's own coordinates, where ``(-)`` is the difference on the joint's manifold: plain for
  hinge and slide, the rotation vector of ``q*^-1 q`` for a ball joint's quaternion, both
  (position, then rotation) for a free joint; weights are per degree of freedom (1, 3 or 6);
* a **distance** term, a soft obstacle beside the hard ``[obstacles]``:
  ``w sum_{t=1..T} max(0, m - d_t)^2`` with d_t the smallest signed distance at state t between
  two groups of geoms (named, or by name prefix), from the same closed-form distances the
  obstacle check uses (``mjx_mppi.tasks._distance``; C MuJoCo's ``mj_geomDistance`` on the
  host); margin m and weight w are run-time parameters.

Targets and weights live in the task's ``params`` (a flat dict of arrays, e.g.
``"site.fingertip.target"``), which the planner keeps in its state: changing one between MPC
steps compiles nothing. A rollout records only what the cost reads: the ``Trace`` (sites,
bodies and sensors named by the terms or asked for by the task), not the whole ``mjx.Data``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import TaskError
from mjx_mppi.tasks import _distance as distance

_OBJ = {
    "geom": mujoco.mjtObj.mjOBJ_GEOM,
    "site": mujoco.mjtObj.mjOBJ_SITE,
    "body": mujoco.mjtObj.mjOBJ_BODY,
    "joint": mujoco.mjtObj.mjOBJ_JOINT,
    "sensor": mujoco.mjtObj.mjOBJ_SENSOR,
}
_POINT_KEYS = {"name", "target", "target_site", "target_body", "mocap", "weight", "terminal_weight"}
_DISTANCE_KEYS = {"name", "geoms", "prefixes", "others", "other_prefixes", "margin", "weight"}
# mj_geomDistance reports min(distance, distmax): far enough that no margin reaches it.
HOST_DISTANCE_MAX = 1e3
_JOINT_KEYS = {"name", "target", "weight", "terminal_weight", "velocity_target", "velocity_weight"}
_CONTACT_KEYS = {"name", "geoms", "prefixes", "others", "other_prefixes", "quantity", "weight"}
# What a [[cost.contact]] term sums over the contacts between its groups, per state.
CONTACT_QUANTITIES = ("force", "count", "depth")
# (qpos size, dof count) of each joint type.
_JOINT_SIZES = {
    mujoco.mjtJoint.mjJNT_FREE: (7, 6),
    mujoco.mjtJoint.mjJNT_BALL: (4, 3),
    mujoco.mjtJoint.mjJNT_SLIDE: (1, 1),
    mujoco.mjtJoint.mjJNT_HINGE: (1, 1),
}


class CostTerm(NamedTuple):
    """One named term. kind: "site" | "body" | "joint"; name and id of the object;
    source: where a point term's target comes from ("param" | "site" | "body" | "mocap"), with
    ``source_name``/``source_id`` (mocap: the mocap index) and ``offset`` (mocap: the target's
    position in the mocap body's frame, a geom or site on it); for joints the joint type and
    its qpos and dof address and size."""

    kind: str
    name: str
    index: int
    source: str = "param"
    source_name: str = ""
    source_id: int = -1
    joint_type: int = -1
    qpos_adr: int = 0
    qpos_size: int = 0
    dof_adr: int = 0
    dof_size: int = 0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def prefix(self) -> str:
        """The prefix of this term's parameter names, e.g. ``"site.fingertip"``."""
        return f"{self.kind}.{self.name}"


class DistanceTerm(NamedTuple):
    """A soft distance term: its name and the two geom groups (``distance.GeomPairs``: every
    robot geom against every obstacle geom, with their ``mjtGeom`` types)."""

    name: str
    robot_geoms: tuple[int, ...]
    obstacle_geoms: tuple[int, ...]
    robot_types: tuple[int, ...]
    obstacle_types: tuple[int, ...]
    kind: str = "distance"
    source: str = "param"

    @property
    def prefix(self) -> str:
        """The prefix of this term's parameter names, ``"distance.<name>"``."""
        return f"distance.{self.name}"


class ContactTerm(NamedTuple):
    """A contact term: its name, the geoms of its first group and of the second (empty: any
    other geom), and the quantity summed over their contacts per state (``CONTACT_QUANTITIES``:
    the normal force in newtons, the number of contacts, the penetration depth in metres)."""

    name: str
    geoms: tuple[int, ...]
    others: tuple[int, ...]
    quantity: str = "force"
    kind: str = "contact"
    source: str = "param"

    @property
    def prefix(self) -> str:
        """The prefix of this term's parameter names, ``"contact.<name>"``."""
        return f"contact.{self.name}"


class Trace(NamedTuple):
    """What a rollout records per state besides qpos/qvel: site and body names (their world
    position and orientation), sensor names (their ``sensordata`` slice), the distance
    terms (their smallest signed distance) and the contact terms (their quantity)."""

    sites: tuple[str, ...] = ()
    bodies: tuple[str, ...] = ()
    sensors: tuple[str, ...] = ()
    distances: tuple[DistanceTerm, ...] = ()
    contacts: tuple[ContactTerm, ...] = ()


def object_id(mj_model: mujoco.MjModel, kind: str, name: Any, where: str) -> int:
    """The id of the ``kind`` named ``name``; ``TaskError`` listing the model's names if absent."""
    if not isinstance(name, str):
        raise TaskError(f"{where}: a {kind} name must be a string, got {name!r}")
    index = mujoco.mj_name2id(mj_model, _OBJ[kind], name)
    if index < 0:
        count = {
            "geom": mj_model.ngeom,
            "site": mj_model.nsite,
            "body": mj_model.nbody,
            "joint": mj_model.njnt,
            "sensor": mj_model.nsensor,
        }[kind]
        names = [mujoco.mj_id2name(mj_model, _OBJ[kind], i) for i in range(count)]
        raise TaskError(f"{where}: no {kind} named {name!r} in the model; its {kind}s are {names}")
    return int(index)


def _array(
    value: Any, shape: tuple[int, ...], label: str, where: str, *, nonnegative: bool = False
) -> np.ndarray:
    """A finite float64 array of ``shape`` (a scalar is broadcast)."""
    array = validate.real_array(value)
    if array is None:
        raise TaskError(f"{where}: {label} must be a number or a list of numbers, got {value!r}")
    if array.ndim == 0:
        array = np.full(shape, float(array))
    if array.shape != shape:
        raise TaskError(
            f"{where}: {label} has shape {array.shape}, expected {shape}; fix its length"
        )
    if not np.isfinite(array).all():
        raise TaskError(f"{where}: {label} contains NaN or infinite values; use finite numbers")
    if nonnegative and (array < 0).any():
        raise TaskError(
            f"{where}: {label} has negative entries {array.tolist()}; cost weights must be >= 0"
        )
    return array


def _entry(kind: str, entry: Any, position: int, where: str) -> tuple[Mapping[str, Any], str]:
    """(the entry as a mapping, its label for messages), keys checked."""
    label = f"cost.{kind}[{position}]"
    if not isinstance(entry, Mapping):
        raise TaskError(
            f"{where}: {label} must be a table (name = ..., weight = ...), got {entry!r}"
        )
    allowed = {"joint": _JOINT_KEYS, "distance": _DISTANCE_KEYS, "contact": _CONTACT_KEYS}.get(
        kind, _POINT_KEYS
    )
    validate.known_keys(entry, allowed, where, label)
    if "name" not in entry:
        raise TaskError(f"{where}: {label} needs a name (the {kind} the term is about)")
    return entry, f"cost.{kind}.{entry['name']}"


def _point_term(mj_model, kind: str, entry: Mapping[str, Any], label: str, where: str):
    """(CostTerm, its parameters) of a site or body term."""
    index = object_id(mj_model, kind, entry["name"], f"{where}: {label}")
    sources = [k for k in ("target", "target_site", "target_body", "mocap") if k in entry]
    if len(sources) != 1:
        raise TaskError(
            f"{where}: {label} needs exactly one of target = [x, y, z], target_site, target_body "
            "or mocap, "
            f"got {sources or 'none'}"
        )
    params = {
        f"{kind}.{entry['name']}.weight": _array(
            entry.get("weight", 1.0), (3,), f"{label}.weight", where, nonnegative=True
        ),
        f"{kind}.{entry['name']}.terminal_weight": _array(
            entry.get("terminal_weight", 0.0),
            (3,),
            f"{label}.terminal_weight",
            where,
            nonnegative=True,
        ),
    }
    source = sources[0]
    if source == "target" and isinstance(entry["target"], Mapping):
        return _scene_target(mj_model, kind, entry, index, params, label, where)
    if source == "target":
        params[f"{kind}.{entry['name']}.target"] = _array(
            entry["target"], (3,), f"{label}.target", where
        )
        return CostTerm(kind, entry["name"], index), params
    if source == "mocap":
        body = object_id(mj_model, "body", entry["mocap"], f"{where}: {label}.mocap")
        mocap = int(mj_model.body_mocapid[body])
        if mocap < 0:
            raise TaskError(
                f"{where}: {label}.mocap: body {entry['mocap']!r} is not a mocap body; add "
                'mocap="true" '
                "to it in the MJCF, or use target_body to follow it"
            )
        return CostTerm(kind, entry["name"], index, "mocap", entry["mocap"], mocap), params
    other = "site" if source == "target_site" else "body"
    source_id = object_id(mj_model, other, entry[source], f"{where}: {label}.{source}")
    return CostTerm(kind, entry["name"], index, other, entry[source], source_id), params


def _scene_target(mj_model, kind: str, entry, index: int, params: dict, label: str, where: str):
    """(CostTerm, its parameters) of a term whose target is an object of the scene, ``target =
    { geom | site | body = "name" }``: on a static body, its world position read from the model
    at load time (the term's ``target`` parameter, which ``params`` may move); on a mocap body,
    the mocap pose at run time (with the object's offset in that body's frame); a site or body
    that moves with joints is followed as it moves; a geom on such a body is refused."""
    given = entry["target"]
    names = [k for k in ("geom", "site", "body") if k in given]
    if len(names) != 1 or set(given) - {"geom", "site", "body"}:
        raise TaskError(
            f"{where}: {label}.target must be [x, y, z] or a table naming one object of the scene, "
            f'e.g. target = {{ geom = "target" }} (or site = ..., body = ...); got {given!r}'
        )
    obj = names[0]
    obj_id = object_id(mj_model, obj, given[obj], f"{where}: {label}.target.{obj}")
    body = {
        "geom": lambda: int(mj_model.geom_bodyid[obj_id]),
        "site": lambda: int(mj_model.site_bodyid[obj_id]),
        "body": lambda: obj_id,
    }[obj]()
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    position = {"geom": data.geom_xpos, "site": data.site_xpos, "body": data.xpos}[obj][obj_id]
    mocap = int(mj_model.body_mocapid[body])
    name = entry["name"]
    if mocap >= 0:
        # The object's position in the mocap body's frame (constant: nothing moves inside it).
        rotation = data.xmat[body].reshape(3, 3)
        offset = tuple(float(x) for x in rotation.T @ (position - data.xpos[body]))
        return CostTerm(kind, name, index, "mocap", given[obj], mocap, offset=offset), params
    if int(mj_model.body_weldid[body]) == 0:  # welded to the world: fixed, read now
        params[f"{kind}.{name}.target"] = np.array(position, np.float64)
        return CostTerm(kind, name, index), params
    if obj == "geom":
        raise TaskError(
            f"{where}: {label}.target: geom {given[obj]!r} is on body "
            f"{mujoco.mj_id2name(mj_model, _OBJ['body'], body)!r}, which moves with its joints; "
            "add a site at the geom and use target = { site = ... }, or target = { body = ... }"
        )
    return CostTerm(kind, name, index, obj, given[obj], obj_id), params


def _geom_group(mj_model, entry, names_key: str, prefixes_key: str, label: str, where: str):
    """Sorted geom ids named by ``entry[names_key]`` or matching ``entry[prefixes_key]``."""
    chosen = set()
    geom_names = [mujoco.mj_id2name(mj_model, _OBJ["geom"], i) or "" for i in range(mj_model.ngeom)]
    for key in (names_key, prefixes_key):
        listed = entry.get(key) or []
        if isinstance(listed, str) or not isinstance(listed, Sequence):
            raise TaskError(f"{where}: {label}.{key} must be a list of strings, got {listed!r}")
        for item in listed:
            if key == names_key:
                chosen.add(object_id(mj_model, "geom", item, f"{where}: {label}.{key}"))
                continue
            matched = [g for g, n in enumerate(geom_names) if item and n.startswith(item)]
            if not matched:
                raise TaskError(
                    f"{where}: {label}.{key}: no geom name starts with {item!r}; its geoms are "
                    f"{geom_names}"
                )
            chosen.update(matched)
    if not chosen:
        raise TaskError(
            f"{where}: {label} needs geoms in {names_key} or {prefixes_key} (names, or name "
            "prefixes); got none"
        )
    return tuple(sorted(chosen))


def _distance_term(mj_model, entry: Mapping[str, Any], label: str, where: str):
    """(DistanceTerm, its parameters) of a ``[[cost.distance]]`` entry."""
    robot = _geom_group(mj_model, entry, "geoms", "prefixes", label, where)
    others = _geom_group(mj_model, entry, "others", "other_prefixes", label, where)
    if set(robot) & set(others):
        raise TaskError(
            f"{where}: {label}: geoms {sorted(set(robot) & set(others))} are in both groups; "
            "the distance is between two disjoint groups"
        )
    kinds = [int(t) for t in mj_model.geom_type]
    for a in robot:
        for b in others:
            if frozenset((kinds[a], kinds[b])) not in distance.PAIR_TYPES:
                raise TaskError(
                    f"{where}: {label}: no closed-form distance between geom "
                    f"{mujoco.mj_id2name(mj_model, _OBJ['geom'], a)!r} and "
                    f"{mujoco.mj_id2name(mj_model, _OBJ['geom'], b)!r} (types "
                    f"{mujoco.mjtGeom(kinds[a]).name}, {mujoco.mjtGeom(kinds[b]).name}); use "
                    "spheres, capsules, boxes, cylinders or planes"
                )
    name = entry["name"]
    params = {
        f"distance.{name}.margin": _array(
            entry.get("margin", 0.05), (), f"{label}.margin", where, nonnegative=True
        ),
        f"distance.{name}.weight": _array(
            entry.get("weight", 1.0), (), f"{label}.weight", where, nonnegative=True
        ),
    }
    term = DistanceTerm(
        name, robot, others, tuple(kinds[g] for g in robot), tuple(kinds[g] for g in others)
    )
    return term, params


def _contact_term(mj_model, entry: Mapping[str, Any], label: str, where: str):
    """(ContactTerm, its parameters) of a ``[[cost.contact]]`` entry: a contact must be able to
    occur between the groups (contacts on, a geom pair of different bodies passing the
    contype/conaffinity filter, or an explicit ``<pair>``), else the term could never act."""
    geoms = _geom_group(mj_model, entry, "geoms", "prefixes", label, where)
    given = entry.get("others") or entry.get("other_prefixes")
    others = _geom_group(mj_model, entry, "others", "other_prefixes", label, where) if given else ()
    quantity = entry.get("quantity", "force")
    if quantity not in CONTACT_QUANTITIES:
        raise TaskError(
            f"{where}: {label}.quantity must be one of {list(CONTACT_QUANTITIES)} (the normal "
            f"force, the number of contacts, the penetration depth), got {quantity!r}"
        )
    if not _can_touch(mj_model, geoms, others):
        raise TaskError(
            f"{where}: {label}: no contact can occur between its geoms and "
            f"{'its others' if others else 'any other geom'} (contacts disabled, or every pair "
            "filtered out by contype/conaffinity or on one body); the term would never act"
        )
    name = entry["name"]
    weight = _array(entry.get("weight", 1.0), (), f"{label}.weight", where, nonnegative=True)
    return ContactTerm(name, geoms, others, quantity), {f"contact.{name}.weight": weight}


def _can_touch(mj_model, geoms: tuple[int, ...], others: tuple[int, ...]) -> bool:
    """Whether a contact between ``geoms`` and ``others`` (empty: any geom) can occur."""
    if mj_model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT):
        return False
    pairs = list(zip(mj_model.pair_geom1.tolist(), mj_model.pair_geom2.tolist(), strict=True))
    second = list(others) if others else list(range(mj_model.ngeom))
    if any((a in geoms and b in second) or (b in geoms and a in second) for a, b in pairs):
        return True
    return bool(collision_filter(mj_model)[np.ix_(list(geoms), second)].any())


def collision_filter(mj_model) -> np.ndarray:
    """(ngeom, ngeom) bool: the geom pairs of different bodies that the contype/conaffinity
    filter lets collide (either way round), as MuJoCo's broad phase filters them."""
    can = (mj_model.geom_contype[:, None] & mj_model.geom_conaffinity[None, :]) != 0
    return (can | can.T) & (mj_model.geom_bodyid[:, None] != mj_model.geom_bodyid[None, :])


def _joint_term(mj_model, entry: Mapping[str, Any], label: str, where: str):
    """(CostTerm, its parameters) of a joint term."""
    index = object_id(mj_model, "joint", entry["name"], f"{where}: {label}")
    joint_type = int(mj_model.jnt_type[index])
    nq, ndof = _JOINT_SIZES[joint_type]
    qadr, dadr = int(mj_model.jnt_qposadr[index]), int(mj_model.jnt_dofadr[index])
    target = _array(
        entry.get("target", mj_model.qpos0[qadr : qadr + nq]), (nq,), f"{label}.target", where
    )
    if nq == 7 or nq == 4:
        quat = target[-4:]
        if np.linalg.norm(quat) < 1e-9:
            raise TaskError(
                f"{where}: {label}.target's quaternion is zero; give a unit quaternion (w, x, y, z)"
            )
        target = np.concatenate([target[:-4], quat / np.linalg.norm(quat)])
    name = entry["name"]
    params = {
        f"joint.{name}.target": target,
        f"joint.{name}.weight": _array(
            entry.get("weight", 1.0), (ndof,), f"{label}.weight", where, nonnegative=True
        ),
        f"joint.{name}.terminal_weight": _array(
            entry.get("terminal_weight", 0.0),
            (ndof,),
            f"{label}.terminal_weight",
            where,
            nonnegative=True,
        ),
        f"joint.{name}.velocity_target": _array(
            entry.get("velocity_target", 0.0), (ndof,), f"{label}.velocity_target", where
        ),
        f"joint.{name}.velocity_weight": _array(
            entry.get("velocity_weight", 0.0),
            (ndof,),
            f"{label}.velocity_weight",
            where,
            nonnegative=True,
        ),
    }
    term = CostTerm(
        "joint",
        name,
        index,
        joint_type=joint_type,
        qpos_adr=qadr,
        qpos_size=nq,
        dof_adr=dadr,
        dof_size=ndof,
    )
    return term, params


def parse_terms(mj_model: mujoco.MjModel, sections: Mapping[str, Any], where: str):
    """(terms, their default parameters) from ``{"site": [...], "body": [...], "joint": [...]}``
    (lists of tables as in a task file's ``[[cost.site]]``); ``TaskError`` naming the entry."""
    terms, params = [], {}
    for kind in ("site", "body", "joint", "distance", "contact"):
        entries = sections.get(kind) or []
        if (
            isinstance(entries, Mapping)
            or not isinstance(entries, Sequence)
            or isinstance(entries, str)
        ):
            raise TaskError(
                f"{where}: cost.{kind} must be a list of tables ([[cost.{kind}]] in a task file), "
                f"got {entries!r}"
            )
        for position, raw in enumerate(entries):
            entry, label = _entry(kind, raw, position, where)
            if kind == "distance":
                term, values = _distance_term(mj_model, entry, label, where)
            elif kind == "contact":
                term, values = _contact_term(mj_model, entry, label, where)
            elif kind == "joint":
                term, values = _joint_term(mj_model, entry, label, where)
            else:
                term, values = _point_term(mj_model, kind, entry, label, where)
            if any(t.prefix == term.prefix for t in terms):
                raise TaskError(f"{where}: {label} is given twice; merge the two entries into one")
            terms.append(term)
            params.update(values)
    return tuple(terms), params


def make_trace(
    mj_model: mujoco.MjModel, terms: Sequence[CostTerm], extra: Mapping[str, Any] | None, where: str
) -> Trace:
    """The sites, bodies and sensors a rollout records: those the terms read plus ``extra``
    (``{"sites": [...], "bodies": [...], "sensors": [...]}``, for a custom cost)."""
    extra = dict(extra or {})
    validate.known_keys(extra, {"sites", "bodies", "sensors"}, where, "trace")
    names = {}
    for key, kind in (("sites", "site"), ("bodies", "body"), ("sensors", "sensor")):
        listed = extra.get(key) or []
        if isinstance(listed, str) or not isinstance(listed, Sequence):
            raise TaskError(f"{where}: trace.{key} must be a list of {kind} names, got {listed!r}")
        for name in listed:
            object_id(mj_model, kind, name, f"{where}: trace.{key}")
        from_terms = [t.name for t in terms if t.kind == kind] + [
            t.source_name for t in terms if t.source == kind
        ]
        names[key] = tuple(dict.fromkeys([*from_terms, *listed]))
    return Trace(
        **names,
        distances=tuple(t for t in terms if t.kind == "distance"),
        contacts=tuple(t for t in terms if t.kind == "contact"),
    )


def mocap_params(mj_model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """The mocap bodies' poses as run-time parameters (empty without mocap bodies)."""
    if mj_model.nmocap == 0:
        return {}
    bodies = [int(np.flatnonzero(mj_model.body_mocapid == i)[0]) for i in range(mj_model.nmocap)]
    return {
        "mocap_pos": mj_model.body_pos[bodies].copy(),
        "mocap_quat": mj_model.body_quat[bodies].copy(),
    }


def check_user_params(
    values: Mapping[str, Any] | None, reserved: Mapping[str, Any], where: str
) -> dict[str, np.ndarray]:
    """A custom cost's own parameters: finite real arrays under names the task does not use."""
    out = {}
    if values is not None and not isinstance(values, Mapping):
        raise TaskError(f"{where}: params must map names to arrays, got {values!r}")
    for name, value in (values or {}).items():
        if not isinstance(name, str) or name in reserved:
            raise TaskError(
                f"{where}: params name {name!r} is taken by the task's own parameters; rename it"
            )
        array = validate.real_array(value)
        if array is None or not np.isfinite(array).all():
            raise TaskError(
                f"{where}: params[{name!r}] must be a finite number or array, got {value!r}"
            )
        out[name] = array
    return out


# -- traceable evaluation -------------------------------------------------------------------------


def observe(model: mujoco.MjModel, trace: Trace, data) -> dict[str, dict[str, Any]]:
    """The traced quantities of ``data`` (an ``mjx.Data`` or ``mujoco.MjData`` after its
    kinematics): ``{"site_xpos": {name: (3,)}, "site_xmat": {name: (3, 3)}, "xpos": {name: (3,)},
    "xquat": {name: (4,)}, "sensordata": {name: (dim,)}}``."""
    site = {n: mujoco.mj_name2id(model, _OBJ["site"], n) for n in trace.sites}
    body = {n: mujoco.mj_name2id(model, _OBJ["body"], n) for n in trace.bodies}
    sensor = {n: mujoco.mj_name2id(model, _OBJ["sensor"], n) for n in trace.sensors}
    sensors = {n: (int(model.sensor_adr[i]), int(model.sensor_dim[i])) for n, i in sensor.items()}
    observed = {
        "site_xpos": {n: data.site_xpos[i] for n, i in site.items()},
        "site_xmat": {n: data.site_xmat[i].reshape(3, 3) for n, i in site.items()},
        "xpos": {n: data.xpos[i] for n, i in body.items()},
        "xquat": {n: data.xquat[i] for n, i in body.items()},
        "sensordata": {n: data.sensordata[a : a + d] for n, (a, d) in sensors.items()},
    }
    if trace.distances:
        observed["distance"] = {t.name: _smallest_distance(model, t, data) for t in trace.distances}
    if trace.contacts:
        observed["contact"] = {t.name: contact_quantity(model, t, data) for t in trace.contacts}
    return observed


def contact_quantity(model: mujoco.MjModel, term: ContactTerm, data):
    """The term's quantity summed over the contacts between its groups in ``data`` (after its
    forward pass): C MuJoCo's contact list and ``mj_contactForce`` for an ``MjData``, MJX's
    contact arrays and constraint forces for an ``mjx.Data`` (the JAX backend's layout: one
    slot per candidate contact, active where its distance is below its margin)."""
    geoms, others = set(term.geoms), set(term.others)

    def matches(a: int, b: int) -> bool:
        return (a in geoms and (not others or b in others)) or (
            b in geoms and (not others or a in others)
        )

    if isinstance(data, mujoco.MjData):
        total, force = 0.0, np.zeros(6)
        for i in range(data.ncon):
            contact = data.contact[i]
            if contact.exclude or not matches(int(contact.geom[0]), int(contact.geom[1])):
                continue
            if term.quantity == "count":
                total += 1.0
            elif term.quantity == "depth":
                total += max(0.0, -float(contact.dist))
            else:
                mujoco.mj_contactForce(model, data, i, force)
                total += float(force[0])
        return total
    return _mjx_contact_quantity(model, term, data)


def _mjx_contact_quantity(model: mujoco.MjModel, term: ContactTerm, data):
    """``contact_quantity`` of an ``mjx.Data`` (traceable; the JAX backend's contact layout:
    the geom ids traced, the constraint addresses and dimensions static)."""
    contact, dtype = data._impl.contact, data.qpos.dtype
    if contact.dist.shape[0] == 0:
        return jnp.asarray(0.0, dtype)
    first, second = contact.geom[:, 0], contact.geom[:, 1]
    mine = np.asarray(term.geoms)

    def other(g):
        return jnp.isin(g, np.asarray(term.others)) if term.others else jnp.ones(g.shape, bool)

    matched = (jnp.isin(first, mine) & other(second)) | (jnp.isin(second, mine) & other(first))
    address = np.asarray(contact.efc_address)
    active = matched & (contact.dist < contact.includemargin) & (address >= 0)
    if term.quantity == "count":
        return jnp.sum(active.astype(dtype))
    if term.quantity == "depth":
        return jnp.sum(jnp.where(active, jnp.maximum(-contact.dist, 0.0), 0.0))
    dims = np.asarray(contact.dim)
    pyramidal = model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    normal = jnp.zeros(dims.shape[0], dtype)
    for dim in np.unique(dims):
        rows = np.flatnonzero(dims == dim)
        # The normal force: the sum of the pyramid's edge forces (mujoco.mjx's _decode_pyramid),
        # the first row of an elliptic cone.
        width = (1 if dim == 1 else 2 * (int(dim) - 1)) if pyramidal else 1
        rows_address = np.maximum(address[rows], 0)[:, None] + np.arange(width)[None]
        normal = normal.at[rows].set(data._impl.efc_force[rows_address].sum(axis=1))
    return jnp.sum(jnp.where(active, normal, 0.0))


def _smallest_distance(model: mujoco.MjModel, term: DistanceTerm, data):
    """The smallest signed distance between the term's two geom groups in ``data``: C MuJoCo's
    ``mj_geomDistance`` for an ``MjData`` (capped at ``HOST_DISTANCE_MAX``), else the closed
    form of ``mjx_mppi.tasks._distance`` (traceable; ``data`` after its kinematics)."""
    if isinstance(data, mujoco.MjData):
        return min(
            mujoco.mj_geomDistance(model, data, a, b, HOST_DISTANCE_MAX, None)
            for a in term.robot_geoms
            for b in term.obstacle_geoms
        )
    return jnp.minimum(jnp.min(distance.make_pair_distances(model, term)(data)), HOST_DISTANCE_MAX)


def quat_error(q, target):
    """The rotation vector (..., 3) of ``target^-1 q`` for quaternions (..., 4), w first:
    zero at the target, its norm the angle (<= pi) between them. Traceable."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w0, v0 = target[..., :1], -target[..., 1:]  # conjugate of the (unit) target
    w1, v1 = q[..., :1], q[..., 1:]
    w = w0 * w1 - jnp.sum(v0 * v1, axis=-1, keepdims=True)
    v = w0 * v1 + w1 * v0 + jnp.cross(v0, v1)
    sign = jnp.where(w < 0, -1.0, 1.0)  # the shorter way round
    w, v = w * sign, v * sign
    s = jnp.linalg.norm(v, axis=-1, keepdims=True)
    safe = jnp.where(s > 1e-12, s, 1.0)
    return jnp.where(s > 1e-12, v * (2.0 * jnp.arctan2(s, w) / safe), 2.0 * v)


def joint_error(term: CostTerm, qpos, target):
    """``q (-) q*`` (..., dof) of a joint term for qpos (..., nq). Traceable."""
    q = qpos[..., term.qpos_adr : term.qpos_adr + term.qpos_size]
    if term.qpos_size == 1:
        return q - target
    rotation = quat_error(q[..., -4:], target[-4:])
    if term.qpos_size == 4:
        return rotation
    return jnp.concatenate([q[..., :3] - target[:3], rotation], axis=-1)


def point_target(
    term: CostTerm, observed: Mapping[str, Mapping[str, Any]], params: Mapping[str, Any]
):
    """The target point of a site/body term: (3,) or, when it follows a site/body, (..., 3)."""
    if term.source == "param":
        return params[f"{term.prefix}.target"]
    if term.source == "mocap":
        position = params["mocap_pos"][term.source_id]
        if any(term.offset):  # a geom or site on the mocap body, moved and turned with it
            position = position + _rotate(params["mocap_quat"][term.source_id], term.offset)
        return position
    return observed["site_xpos" if term.source == "site" else "xpos"][term.source_name]


def _rotate(quat, vector):
    """``vector`` (3,) turned by the unit quaternion ``quat`` (w, x, y, z). Traceable."""
    quat = quat / jnp.linalg.norm(quat)
    w, axis = quat[0], quat[1:]
    vector = jnp.asarray(vector, quat.dtype)
    inner = jnp.cross(axis, vector) + w * vector
    return vector + 2.0 * jnp.cross(axis, inner)


def point_position(term: CostTerm, observed: Mapping[str, Mapping[str, Any]]):
    """The traced world position of a site/body term's object."""
    return observed["site_xpos" if term.kind == "site" else "xpos"][term.name]


def terms_cost(terms: Sequence[CostTerm], traj, params: Mapping[str, Any]):
    """The named terms' cost of a ``Trajectory`` (states 1..T, the terminal weights on T)."""
    observed = {"site_xpos": traj.site_xpos, "xpos": traj.xpos}
    total = 0.0
    for term in terms:
        p = term.prefix
        if term.kind == "distance":
            gap = jnp.maximum(params[f"{p}.margin"] - traj.distance[term.name][1:], 0.0)
            total = total + params[f"{p}.weight"] * jnp.sum(gap**2)
            continue
        if term.kind == "contact":
            total = total + params[f"{p}.weight"] * jnp.sum(traj.contact[term.name][1:])
            continue
        if term.kind == "joint":
            error = joint_error(term, traj.qpos, params[f"{p}.target"])
            dv = (
                traj.qvel[..., term.dof_adr : term.dof_adr + term.dof_size]
                - params[f"{p}.velocity_target"]
            )
            total = total + jnp.sum(dv[1:] ** 2 * params[f"{p}.velocity_weight"])
        else:
            error = point_position(term, observed) - point_target(term, observed, params)
        total = total + jnp.sum(error[1:] ** 2 * params[f"{p}.weight"])
        total = total + jnp.sum(error[-1] ** 2 * params[f"{p}.terminal_weight"])
    return total


def cast_params(params: Mapping[str, Any], dtype) -> dict[str, Any]:
    """The parameters as JAX arrays of ``dtype`` (a flat dict: a pytree with sorted keys)."""
    return {k: jnp.asarray(v, dtype) for k, v in params.items()}


def describe(params: Mapping[str, Any]) -> str:
    """``name (shape)`` of every parameter, for error messages."""
    return ", ".join(f"{k} {tuple(np.shape(v))}" for k, v in sorted(params.items())) or "none"
