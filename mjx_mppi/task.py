"""A planning task: an MJCF scene plus start state, horizon, cost and constraints.

A task is what the planner optimises over (hydrax's task/algorithm split): it knows nothing of
sampling or weights. It owns the facts every rollout and plant shares: the decision actuators
and how a decision vector becomes a full ``ctrl`` (``full_controls``), and the cost of a
``Trajectory`` (``cost``). Tasks come from Python (``make_task``) or from a TOML file beside
an MJCF model (``mjx_mppi.task_file.load_task``); both go through the same validation, which
raises ``TaskError`` naming the field and the fix before anything is compiled.

Cost (the paper's section 5): with q_t, v_t the state after t steps and u_t the decision
controls actually applied,
``sum_{t=1..T} |q_t - q*|^2_Wq + |v_t - v*|^2_Wv  +  |q_T - q*|^2_WqT + |v_T - v*|^2_WvT
  + sum_{t=0..T-1} |u_t|^2_R``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi import model_check, validate
from mjx_mppi.config import check_defaults
from mjx_mppi.errors import TaskError

CONTROL_BOUND_MODES = ("reject", "clip")
COST_VECTORS = (
    "qpos_target", "qvel_target", "qpos_weight", "qvel_weight",
    "terminal_qpos_weight", "terminal_qvel_weight", "control_weight",
)
BOUND_VECTORS = ("qpos_lower", "qpos_upper", "qvel_lower", "qvel_upper")

# The task-file name of each make_task argument, for error messages.
FIELD_LABEL = {
    "qpos0": "start.qpos", "qvel0": "start.qvel", "ctrl0": "start.ctrl", "control_bounds": "bounds.controls",
    "obstacle_geoms": "obstacles.geoms", "obstacle_prefixes": "obstacles.prefixes", "obstacle_margin": "obstacles.margin",
    **{k: f"cost.{k}" for k in COST_VECTORS},
    **{k: f"bounds.{k}" for k in BOUND_VECTORS},
}


class Trajectory(NamedTuple):
    """One rolled-out control sequence, as seen by a cost function.

    Shapes (T = horizon, nu = decision actuators): ``qpos (T+1, nq)``, ``qvel (T+1, nv)``,
    ``controls (T, nu)`` (as applied, i.e. after clipping under ``controls = "clip"``),
    ``body_pos (T+1, 3)`` world position of the task's body. Index 0 is the start state.
    """

    qpos: Any
    qvel: Any
    controls: Any
    body_pos: Any


CostFn = Callable[[Trajectory], Any]


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """An immutable planning problem on an MJCF scene. Build with ``make_task``/``load_task``.

    Arrays are float64 numpy on the host; the rollout casts them to the JAX default dtype.
    ``decision_actuators`` are the actuators the planner controls (nu of them); all others
    are held at ``ctrl_fixed``. ``ctrl_lower``/``ctrl_upper`` (nu,) are the decision
    actuators' ctrlrange (+-inf where unlimited). ``ctrl0`` (T, nu) is the nominal control
    sequence, the planner's first mean.
    """

    name: str
    mj_model: mujoco.MjModel
    horizon: int
    qpos0: np.ndarray
    qvel0: np.ndarray
    ctrl0: np.ndarray
    decision_actuators: np.ndarray
    ctrl_fixed: np.ndarray
    ctrl_lower: np.ndarray
    ctrl_upper: np.ndarray
    control_bounds: str
    qpos_target: np.ndarray
    qvel_target: np.ndarray
    qpos_weight: np.ndarray
    qvel_weight: np.ndarray
    terminal_qpos_weight: np.ndarray
    terminal_qvel_weight: np.ndarray
    control_weight: np.ndarray
    qpos_lower: np.ndarray
    qpos_upper: np.ndarray
    qvel_lower: np.ndarray
    qvel_upper: np.ndarray
    body_id: int
    obstacles: Any  # mjx_mppi.collision.ObstacleSpec or None
    custom_cost: CostFn | None
    planner_defaults: Mapping[str, Any]
    mpc_defaults: Mapping[str, Any]
    source: str

    @property
    def nu(self) -> int:
        """Number of decision actuators."""
        return int(self.decision_actuators.size)

    @property
    def num_decisions(self) -> int:
        """m = T * nu, the dimension of the decision variable u."""
        return self.horizon * self.nu

    @functools.cached_property
    def mjx_model(self):
        """The MJX model (built on first use, so constructing a task compiles nothing)."""
        return model_check.put_model(self.mj_model, self.source)

    @functools.cached_property
    def cost(self) -> CostFn:
        """The cost of a ``Trajectory``: the custom cost if one was given, else the quadratic
        cost of the module docstring. Traceable; returns a scalar."""
        return self.custom_cost or quadratic_cost(self)

    def full_controls(self, controls):
        """Decision controls ``(..., nu)`` -> the full ``ctrl`` vector ``(..., model.nu)``, the
        fixed actuators at ``ctrl_fixed``. Traceable (a JAX array out)."""
        controls = jnp.asarray(controls)
        dtype = jnp.result_type(controls.dtype, float)
        full = jnp.broadcast_to(jnp.asarray(self.ctrl_fixed, dtype), (*controls.shape[:-1], self.mj_model.nu))
        return full.at[..., jnp.asarray(self.decision_actuators)].set(controls.astype(dtype))

    def applied_controls(self, controls):
        """Decision controls ``(..., nu)`` as the plant receives them: clipped to the ctrlrange
        under ``control_bounds = "clip"``, unchanged under ``"reject"`` (where a sample outside
        is infeasible instead). Traceable."""
        if self.control_bounds != "clip":
            return controls
        dtype = jnp.result_type(float)
        return jnp.clip(controls, jnp.asarray(self.ctrl_lower, dtype), jnp.asarray(self.ctrl_upper, dtype))

    def __repr__(self) -> str:
        """A one-line description: name, horizon, nu, control mode, obstacle count."""
        return (
            f"Task({self.name!r}, horizon={self.horizon}, nu={self.nu}, "
            f"control_bounds={self.control_bounds!r}, obstacles="
            f"{0 if self.obstacles is None else len(self.obstacles.obstacle_geoms)})"
        )


def quadratic_cost(task: Task) -> CostFn:
    """The task's quadratic cost (module docstring) as a function of a ``Trajectory``."""
    # numpy constants, not JAX arrays: the function is built once and traced many times.
    dtype = np.dtype(jnp.result_type(float))
    c = {k: np.asarray(getattr(task, k), dtype) for k in COST_VECTORS}

    def cost(traj: Trajectory):
        dq = traj.qpos[1:] - c["qpos_target"]
        dv = traj.qvel[1:] - c["qvel_target"]
        running = jnp.sum(dq**2 * c["qpos_weight"]) + jnp.sum(dv**2 * c["qvel_weight"])
        terminal = jnp.sum(dq[-1] ** 2 * c["terminal_qpos_weight"]) + jnp.sum(dv[-1] ** 2 * c["terminal_qvel_weight"])
        effort = jnp.sum(traj.controls**2 * c["control_weight"])
        return running + terminal + effort

    return cost


def _vector(
    value: Any, length: int, field: str, where: str, *, default: float | None, allow_inf: bool = False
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
        raise TaskError(f"{where}: {label} contains {kind} values {array.tolist()}; use finite numbers")
    return array


def _names(value: Any, field: str, where: str) -> list[str]:
    """A validated list of geom names (empty for None)."""
    label = FIELD_LABEL[field]
    if value is None:
        return []
    if isinstance(value, str) or not isinstance(value, Sequence) or not all(isinstance(v, str) for v in value):
        raise TaskError(f"{where}: {label} must be a list of strings, got {value!r}")
    return list(value)


def _controls(mj_model: mujoco.MjModel, fixed_controls, where: str) -> dict[str, Any]:
    """Decision actuators, fixed controls and the decision ctrlrange (+-inf where unlimited)."""
    limited = mj_model.actuator_ctrllimited.astype(bool)
    lo, hi = mj_model.actuator_ctrlrange[:, 0].copy(), mj_model.actuator_ctrlrange[:, 1].copy()
    lo[~limited], hi[~limited] = -np.inf, np.inf
    ctrl_fixed = np.zeros(mj_model.nu)
    fixed = np.zeros(mj_model.nu, bool)
    if fixed_controls is not None and not isinstance(fixed_controls, Mapping):
        raise TaskError(f"{where}: fixed_controls must map actuator names to values, got {fixed_controls!r}")
    for actuator, value in (fixed_controls or {}).items():
        index = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, actuator)
        if index < 0:
            names = [mj_model.actuator(i).name for i in range(mj_model.nu)]
            raise TaskError(
                f"{where}: fixed_controls.{actuator}: no actuator named {actuator!r}; actuators are {names}"
            )
        if not validate.is_number(value) or not math.isfinite(value):
            raise TaskError(f"{where}: fixed_controls.{actuator} must be a finite number, got {value!r}")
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
    return dict(decision_actuators=decision, ctrl_fixed=ctrl_fixed, ctrl_lower=lo[decision], ctrl_upper=hi[decision])


def _cost_vectors(values: Mapping[str, Any], nq: int, nv: int, nu: int, where: str) -> dict[str, np.ndarray]:
    """Targets and weights (default 0), weights checked >= 0."""
    vectors = {}
    for field in COST_VECTORS:
        size = nu if field == "control_weight" else nq if "qpos" in field else nv
        vectors[field] = _vector(values.get(field), size, field, where, default=0.0)
        if field.endswith("weight") and (vectors[field] < 0).any():
            raise TaskError(
                f"{where}: {FIELD_LABEL[field]} has negative entries {vectors[field].tolist()}; "
                "cost weights must be >= 0"
            )
    return vectors


def _bounds(values: Mapping[str, Any], qpos0: np.ndarray, qvel0: np.ndarray, where: str) -> dict[str, np.ndarray]:
    """State bounds (default unbounded), checked ordered and containing the start state."""
    bounds = {}
    for kind, start in (("qpos", qpos0), ("qvel", qvel0)):
        lower = _vector(values.get(f"{kind}_lower"), start.size, f"{kind}_lower", where, default=-math.inf, allow_inf=True)
        upper = _vector(values.get(f"{kind}_upper"), start.size, f"{kind}_upper", where, default=math.inf, allow_inf=True)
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


def _obstacles(mj_model, body, geoms, prefixes, margin, where: str):
    """(the model to roll out, the ``ObstacleSpec`` or None) for the obstacle fields."""
    geoms = _names(geoms, "obstacle_geoms", where)
    prefixes = _names(prefixes, "obstacle_prefixes", where)
    if not validate.is_number(margin) or not math.isfinite(margin) or margin < 0:
        raise TaskError(f"{where}: obstacles.margin must be a finite number >= 0, got {margin!r}")
    if not (geoms or prefixes):
        return mj_model, None
    from mjx_mppi import collision

    try:
        spec = collision.resolve_obstacles(mj_model, body, geoms, prefixes, margin=float(margin))
    except TaskError as exc:
        raise TaskError(f"{where}: {exc}") from None
    return collision.prepare_collision_model(mj_model, spec), spec


def _body_id(mj_model: mujoco.MjModel, body: str | None, where: str) -> int:
    """The tracked body: the named one, else the first body that a joint moves."""
    if body is not None:
        if not isinstance(body, str):
            raise TaskError(f"{where}: body must be a body name (string), got {body!r}")
        body_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body)
        if body_id < 0:
            names = [mj_model.body(i).name for i in range(mj_model.nbody)]
            raise TaskError(f"{where}: body {body!r} does not exist in the model; bodies are {names}")
        return int(body_id)
    moving = np.flatnonzero(mj_model.body_jntnum > 0)
    return int(moving[0]) if moving.size else 0


def _check_arguments(mj_model, horizon, control_bounds, cost, vectors, where: str, where_model: str) -> None:
    """The scalar arguments of ``make_task`` and the model's actuators."""
    unknown = sorted(set(vectors) - set(COST_VECTORS) - set(BOUND_VECTORS))
    if unknown:
        raise TaskError(f"{where}: unknown argument {unknown[0]!r}; cost and bound vectors are "
                        f"{list(COST_VECTORS + BOUND_VECTORS)}")
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise TaskError(f"{where}: horizon must be a positive integer number of steps, got {horizon!r}")
    if control_bounds not in CONTROL_BOUND_MODES:
        raise TaskError(
            f"{where}: bounds.controls must be one of {list(CONTROL_BOUND_MODES)}, got {control_bounds!r}"
        )
    if cost is not None and not callable(cost):
        raise TaskError(f"{where}: cost must be a function of a Trajectory returning a scalar, got {cost!r}")
    if mj_model.nu == 0:
        raise TaskError(
            f"{where_model}: the model has no actuators, so there is nothing to plan; add an "
            "<actuator> (e.g. <motor joint=... ctrlrange=...>)"
        )


def make_task(
    model: str | Path | mujoco.MjModel,
    *,
    horizon: int,
    body: str | None = None,
    fixed_controls: Mapping[str, float] | None = None,
    qpos0: Sequence[float] | None = None,
    qvel0: Sequence[float] | None = None,
    ctrl0: Sequence[float] | None = None,
    control_bounds: str = "reject",
    obstacle_geoms: Sequence[str] | None = None,
    obstacle_prefixes: Sequence[str] | None = None,
    obstacle_margin: float = 0.0,
    cost: CostFn | None = None,
    planner_defaults: Mapping[str, Any] | None = None,
    mpc_defaults: Mapping[str, Any] | None = None,
    name: str | None = None,
    source: str = "make_task",
    **vectors: Sequence[float] | float | None,
) -> Task:
    """Build a task from an MJCF path (or a compiled ``mujoco.MjModel``) and Python values.

    ``vectors`` are the cost terms ``COST_VECTORS`` (``qpos_target``, ``qpos_weight``, ...,
    ``control_weight`` (nu,)) and the state bounds ``BOUND_VECTORS`` (nq,) / (nv,), lists or
    scalars (broadcast). ``fixed_controls`` maps actuator names to values they are held at
    (e.g. a constant forward speed); the other actuators are the decision variables. (MuJoCo
    rejects a zero-width ctrlrange, so a fixed actuator is declared here, not in the MJCF.)
    ``ctrl0`` is the nominal control sequence ((nu,) held over the horizon, or (T, nu); inside
    the ctrlrange under ``"reject"``). Defaults: start at the model's ``qpos0`` at rest, nominal
    controls zero (moved into the ctrlrange), targets and weights zero, bounds
    infinite, ``control_bounds="reject"``. ``cost`` replaces the quadratic cost with a JAX
    function of a ``Trajectory`` returning a scalar. Raises ``TaskError`` naming the field.
    """
    mj_model, where_model = model_check.load_model(model, source)
    where = source
    _check_arguments(mj_model, horizon, control_bounds, cost, vectors, where, where_model)
    controls = _controls(mj_model, fixed_controls, where)
    nq, nv, nu = mj_model.nq, mj_model.nv, controls["decision_actuators"].size
    start_qpos = mj_model.qpos0.copy() if qpos0 is None else _vector(qpos0, nq, "qpos0", where, default=None)
    start_qvel = _vector(qvel0, nv, "qvel0", where, default=0.0)
    costs = _cost_vectors(vectors, nq, nv, nu, where)
    bounds = _bounds(vectors, start_qpos, start_qvel, where)
    body_id = _body_id(mj_model, body, where)
    mj_model, obstacles = _obstacles(mj_model, body, obstacle_geoms, obstacle_prefixes, obstacle_margin, where)
    mj_model = model_check.check_mjx_support(mj_model, where_model)
    return Task(
        name=name or (Path(where_model).stem if isinstance(model, (str, Path)) else "task"),
        mj_model=mj_model,
        horizon=int(horizon),
        qpos0=start_qpos,
        qvel0=start_qvel,
        ctrl0=validate.control_sequence(f"{where}: start.ctrl", ctrl0, int(horizon), controls["ctrl_lower"],
                                        controls["ctrl_upper"], reject=control_bounds == "reject", error=TaskError),
        control_bounds=control_bounds,
        **controls,
        **costs,
        **bounds,
        body_id=body_id,
        obstacles=obstacles,
        custom_cost=cost,
        planner_defaults=check_defaults(planner_defaults or {}, "planner", where),
        mpc_defaults=check_defaults(mpc_defaults or {}, "mpc", where),
        source=where,
    )
