"""Validation of a task's vector fields, controls and tracked body (``make_task``'s helpers).

Each function checks one group of ``make_task`` arguments against the model and raises
``TaskError`` naming the task-file field (``FIELD_LABEL``) and the fix.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from mjx_mppi import _memory as memory
from mjx_mppi import _validate as validate
from mjx_mppi._errors import ConfigError, TaskError

COST_VECTORS = (
    "qpos_target",
    "qvel_target",
    "qpos_weight",
    "qvel_weight",
    "terminal_qpos_weight",
    "terminal_qvel_weight",
    "control_weight",
)
BOUND_VECTORS = ("qpos_lower", "qpos_upper", "qvel_lower", "qvel_upper")

# The task-file name of each make_task argument, for error messages.
FIELD_LABEL = {
    "qpos0": "start.qpos",
    "qvel0": "start.qvel",
    "control_bounds": "bounds.controls",
    "obstacle_geoms": "obstacles.geoms",
    "obstacle_prefixes": "obstacles.prefixes",
    "obstacle_margin": "obstacles.margin",
    **{k: f"cost.{k}" for k in COST_VECTORS},
    **{k: f"bounds.{k}" for k in BOUND_VECTORS},
}


def vector(
    value: Any,
    length: int,
    field: str,
    where: str,
    *,
    default: float | None,
    allow_inf: bool = False,
) -> np.ndarray:
    """A validated (length,) vector; a scalar is broadcast, None takes the default."""
    label = FIELD_LABEL.get(field, field)
    if value is None:
        if default is None:
            raise TaskError(f"{where}: {label} is required (a list of {length} numbers)")
        return np.full(length, float(default))
    array = validate.real_array(value)
    if array is None:
        raise TaskError(f"{where}: {label} must be a list of {length} numbers, got {value!r}")
    if array.ndim == 0:
        array = np.full(length, float(array))
    if array.ndim != 1 or array.size != length:
        raise TaskError(
            f"{where}: {label} has length {array.size if array.ndim == 1 else array.shape}, "
            f"expected {length} (one per coordinate); fix its length"
        )
    if np.isnan(array).any() or (not allow_inf and np.isinf(array).any()):
        kind = "NaN or infinite" if not allow_inf else "NaN"
        raise TaskError(
            f"{where}: {label} contains {kind} values {array.tolist()}; use finite numbers"
        )
    return array


def names(value: Any, field: str, where: str) -> list[str]:
    """A validated list of geom names (empty for None)."""
    label = FIELD_LABEL[field]
    if value is None:
        return []
    if (
        isinstance(value, str)
        or not isinstance(value, Sequence)
        or not all(isinstance(v, str) for v in value)
    ):
        raise TaskError(f"{where}: {label} must be a list of strings, got {value!r}")
    return list(value)


def controls(mj_model: mujoco.MjModel, fixed_controls, where: str) -> dict[str, Any]:
    """Decision actuators, fixed controls and the decision ctrlrange (+-inf where unlimited)."""
    limited = mj_model.actuator_ctrllimited.astype(bool)
    lo, hi = mj_model.actuator_ctrlrange[:, 0].copy(), mj_model.actuator_ctrlrange[:, 1].copy()
    lo[~limited], hi[~limited] = -np.inf, np.inf
    ctrl_fixed = np.zeros(mj_model.nu)
    fixed = np.zeros(mj_model.nu, bool)
    if fixed_controls is not None and not isinstance(fixed_controls, Mapping):
        raise TaskError(
            f"{where}: fixed_controls must map actuator names to values, got {fixed_controls!r}"
        )
    for actuator, value in (fixed_controls or {}).items():
        index = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, actuator)
        if index < 0:
            names = [mj_model.actuator(i).name for i in range(mj_model.nu)]
            raise TaskError(
                f"{where}: fixed_controls.{actuator}: no actuator named {actuator!r}; actuators "
                f"are {names}"
            )
        if not validate.is_number(value) or not math.isfinite(value):
            raise TaskError(
                f"{where}: fixed_controls.{actuator} must be a finite number, got {value!r}"
            )
        if abs(value) > mujoco.mjMAXVAL:
            raise TaskError(
                f"{where}: fixed_controls.{actuator} = {value:g} is above C MuJoCo's limit "
                f"{mujoco.mjMAXVAL:g} "
                "on any control (it zeroes such a control); pick a smaller value"
            )
        if not lo[index] <= value <= hi[index]:
            raise TaskError(
                f"{where}: fixed_controls.{actuator} = {value} lies outside its ctrlrange "
                f"[{lo[index]}, {hi[index]}]; pick a value inside or widen the ctrlrange"
            )
        fixed[index], ctrl_fixed[index] = True, float(value)
    decision = np.flatnonzero(~fixed)
    if decision.size == 0:
        raise TaskError(
            f"{where}: every actuator is listed in fixed_controls, so nothing is left to plan; "
            "remove the actuators the planner should control from fixed_controls"
        )
    return dict(
        decision_actuators=decision,
        ctrl_fixed=ctrl_fixed,
        ctrl_lower=lo[decision],
        ctrl_upper=hi[decision],
    )


def cost_vectors(
    values: Mapping[str, Any], nq: int, nv: int, nu: int, where: str
) -> dict[str, np.ndarray]:
    """Targets and weights (default 0), weights checked >= 0."""
    vectors = {}
    for field in COST_VECTORS:
        size = nu if field == "control_weight" else nq if "qpos" in field else nv
        vectors[field] = vector(values.get(field), size, field, where, default=0.0)
        if field.endswith("weight") and (vectors[field] < 0).any():
            raise TaskError(
                f"{where}: {FIELD_LABEL[field]} has negative entries {vectors[field].tolist()}; "
                "cost weights must be >= 0"
            )
    return vectors


def bounds(
    values: Mapping[str, Any], qpos0: np.ndarray, qvel0: np.ndarray, where: str
) -> dict[str, np.ndarray]:
    """State bounds (default unbounded), checked ordered and containing the start state."""
    bounds = {}
    for kind, start in (("qpos", qpos0), ("qvel", qvel0)):
        lower = vector(
            values.get(f"{kind}_lower"),
            start.size,
            f"{kind}_lower",
            where,
            default=-math.inf,
            allow_inf=True,
        )
        upper = vector(
            values.get(f"{kind}_upper"),
            start.size,
            f"{kind}_upper",
            where,
            default=math.inf,
            allow_inf=True,
        )
        bad = np.flatnonzero(lower > upper)
        if bad.size:
            i = int(bad[0])
            raise TaskError(
                f"{where}: bounds.{kind}_lower[{i}] = {lower[i]} is greater than "
                f"bounds.{kind}_upper[{i}] = {upper[i]}; swap or fix them"
            )
        outside = np.flatnonzero((start < lower) | (start > upper))
        if outside.size:
            i = int(outside[0])
            raise TaskError(
                f"{where}: start.{kind}[{i}] = {start[i]} lies outside the state bounds "
                f"[{lower[i]}, {upper[i]}]; move the start state inside or widen bounds.{kind}_*"
            )
        bounds[f"{kind}_lower"], bounds[f"{kind}_upper"] = lower, upper
    return bounds


def body_id(mj_model: mujoco.MjModel, body: str | None, where: str) -> int:
    """The tracked body: the named one, else the first body that a joint moves."""
    if body is not None:
        if not isinstance(body, str):
            raise TaskError(f"{where}: body must be a body name (string), got {body!r}")
        body_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body)
        if body_id < 0:
            names = [mj_model.body(i).name for i in range(mj_model.nbody)]
            raise TaskError(
                f"{where}: body {body!r} does not exist in the model; bodies are {names}"
            )
        return int(body_id)
    moving = np.flatnonzero(mj_model.body_jntnum > 0)
    return int(moving[0]) if moving.size else 0


def start_quaternions(
    mj_model: mujoco.MjModel, qpos: np.ndarray, label: str, error: type[ConfigError] = TaskError
) -> np.ndarray:
    """``qpos`` (nq,) with the orientation quaternion (w, x, y, z) of each free and ball joint
    scaled to unit length, as C MuJoCo and MJX normalise it when they step; a quaternion of
    norm below ``mjMINVAL`` (1e-15), which MuJoCo would silently replace with no rotation, is
    refused (``error`` naming ``label``, the slice and the joint)."""
    out = np.array(qpos, np.float64)
    for joint in range(mj_model.njnt):
        kind = int(mj_model.jnt_type[joint])
        if kind not in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL):
            continue
        start = int(mj_model.jnt_qposadr[joint]) + (3 if kind == mujoco.mjtJoint.mjJNT_FREE else 0)
        quaternion = out[start : start + 4]
        norm = float(np.linalg.norm(quaternion))
        if norm < mujoco.mjMINVAL:
            name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, joint) or f"#{joint}"
            raise error(
                f"{label}[{start}:{start + 4}] = {quaternion.tolist()} is the orientation "
                "quaternion (w, x, y, z) "
                f"of {'free' if kind == mujoco.mjtJoint.mjJNT_FREE else 'ball'} joint {name!r} and "
                "has norm "
                f"{norm:g}, so it is no rotation; give a unit quaternion, e.g. [1, 0, 0, 0]"
            )
        out[start : start + 4] = quaternion / norm
    return out


def horizon(mj_model: mujoco.MjModel, steps: Any, seconds: Any, period: Any, where: str) -> int:
    """T, the control steps of the horizon, from ``horizon`` (steps) or ``horizon_seconds``
    (a whole number of control periods of ``period`` x the MJCF timestep), exactly one given;
    ``period`` (``controls.period``) checked an integer >= 1. T and T x period are held below
    2^31 (the planner's int32 counts), and one trajectory of T + 1 states must fit in memory."""
    if isinstance(period, bool) or not isinstance(period, (int, np.integer)) or period < 1:
        raise TaskError(
            f"{where}: controls.period must be an integer >= 1 (simulation steps per control), got "
            f"{period!r}"
        )
    if (steps is None) == (seconds is None):
        raise TaskError(
            f"{where}: give the horizon once, as horizon (control steps) or "
            "controls.horizon_seconds; "
            f"got {'both' if steps is not None else 'neither'}"
        )
    if seconds is None:
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise TaskError(
                f"{where}: horizon must be a positive integer number of steps, got {steps!r}"
            )
        return _bounded(mj_model, int(steps), int(period), where)
    control_dt = float(mj_model.opt.timestep) * int(period)
    count = (
        seconds / control_dt
        if validate.is_number(seconds) and math.isfinite(seconds) and seconds > 0
        else None
    )
    if count is None or round(count) < 1 or abs(count - round(count)) > 1e-6 * max(1.0, count):
        raise TaskError(
            f"{where}: controls.horizon_seconds must be a positive multiple of the control period "
            f"{control_dt:g} s (controls.period {period} x timestep {mj_model.opt.timestep:g} s), "
            f"got {seconds!r}; use a multiple of it or give horizon in steps"
        )
    return _bounded(mj_model, int(round(count)), int(period), where)


def _bounded(mj_model: mujoco.MjModel, steps: int, period: int, where: str) -> int:
    """``steps`` once it and the simulation steps ``steps x period`` are below 2^31 and one
    trajectory's states and controls (float64 on the host) fit in the free memory."""
    if steps * period > validate.INT32_MAX:
        raise TaskError(
            f"{where}: horizon = {steps} control steps"
            + (f" x controls.period {period}" if period > 1 else "")
            + f" is too large: at most {validate.INT32_MAX} simulation steps (the planner counts "
            "in int32); "
            "use a shorter horizon"
        )
    memory.require(
        f"{where}: horizon = {steps}: one trajectory ({steps + 1} states and {steps} controls)",
        (steps + 1) * (mj_model.nq + mj_model.nv + mj_model.nu) * 8,
        "lower the horizon",
        error=TaskError,
    )
    return steps


# The solver options a task's [planner.model] table may set on the planning model (the model the
# rollouts step; the plant keeps the MJCF's). MJX's JAX solver reads exactly these; its line
# search is a fixed-length scan of ls_iterations steps, so ls_iterations is its cost per
# solver iteration under vmap (docs/BENCHMARKS.md, "Solver settings of the planning model").
PLANNING_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
PLANNING_OPTIONS = ("iterations", "ls_iterations", "tolerance", "ls_tolerance", "solver")


def planning_model(options: Any, where: str) -> dict[str, Any]:
    """A task's ``[planner.model]`` table (``make_task(planning_model=...)``) checked: a dict of
    ``PLANNING_OPTIONS`` (iterations, ls_iterations integers >= 1; tolerance, ls_tolerance
    finite >= 0 (ls_tolerance > 0); solver "newton" or "cg"), each a ``TaskError`` naming it."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TaskError(
            f"{where}: [planner.model] must be a table of solver options (e.g. "
            f"{{ iterations = 4, ls_iterations = 8 }}), got {options!r}"
        )
    validate.known_keys(options, PLANNING_OPTIONS, where, "[planner.model]")
    checked: dict[str, Any] = {}
    for key, value in options.items():
        label = f"{where}: [planner.model] {key}"
        if key in ("iterations", "ls_iterations"):
            checked[key] = validate.integer(
                label, value, 1, TaskError, maximum=10_000, why="each is a solver loop per step"
            )
        elif key == "solver":
            if value not in PLANNING_SOLVERS:
                raise TaskError(
                    f"{label} must be one of {list(PLANNING_SOLVERS)} (the solvers MJX's JAX "
                    f"step implements), got {value!r}"
                )
            checked[key] = value
        else:
            checked[key] = validate.finite(
                label, value, positive=True, allow_zero=key == "tolerance", error=TaskError
            )
    return checked


def with_planning_options(mj_model: mujoco.MjModel, options: Mapping[str, Any]):
    """``mj_model`` itself when ``options`` is empty, else a copy with the solver options set
    (``planning_model``'s dict): the model the rollouts plan with."""
    if not options:
        return mj_model
    import copy

    model = copy.deepcopy(mj_model)
    for key, value in options.items():
        setattr(model.opt, key, int(PLANNING_SOLVERS[value]) if key == "solver" else value)
    return model
