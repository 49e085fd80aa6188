"""A planning task: an MJCF scene plus start state, horizon, cost and constraints.

A task is what the planner optimises over (hydrax's task/algorithm split): it knows nothing of
sampling or weights. It owns the facts every rollout and plant shares: the decision actuators
and how a decision vector becomes a full ``ctrl`` (``full_controls``), and the cost of a
``Trajectory`` (``cost``). Tasks come from Python (``make_task``) or from a TOML file beside
an MJCF model (``mjx_mppi.tasks._file.load_task``); both go through the same validation, which
raises ``TaskError`` naming the field and the fix before anything is compiled.

Cost (the paper's section 5): with q_t, v_t the state after t steps and u_t the decision
controls actually applied,
``sum_{t=1..T} |q_t - q*|^2_Wq + |v_t - v*|^2_Wv  +  |q_T - q*|^2_WqT + |v_T - v*|^2_WvT
  + sum_{t=0..T-1} |u_t|^2_R``, plus the named site, body and joint terms of
``mjx_mppi.tasks._terms`` (``sites=``, ``bodies=``, ``joints=``; ``[[cost.site]]`` in a task file).
Every target and weight is a run-time parameter (``Task.params``, kept in the planner state);
a custom ``cost(traj, params)`` replaces the whole cost and may declare its own ``params``.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError, TaskError
from mjx_mppi.tasks import _backend as backends
from mjx_mppi.tasks import _checks as checks
from mjx_mppi.tasks import _model_check as model_check
from mjx_mppi.tasks import _protocol as protocol
from mjx_mppi.tasks import _terms as cost_terms
from mjx_mppi.tasks._checks import BOUND_VECTORS, COST_VECTORS
from mjx_mppi.tasks._randomize import Randomization
from mjx_mppi.tasks._randomize import parse as parse_randomization

if TYPE_CHECKING:
    from mjx_mppi.tasks._collision import ObstacleSpec

CONTROL_BOUND_MODES = ("reject", "clip")


class Trajectory(NamedTuple):
    """One rolled-out control sequence, as seen by a cost function.

    Shapes (T = horizon, nu = decision actuators): ``qpos (T+1, nq)``, ``qvel (T+1, nv)``,
    ``controls (T, nu)`` (as applied, i.e. after clipping under ``controls = "clip"``),
    ``body_pos (T+1, 3)`` world position of the task's body. Index 0 is the start state;
    state t is the one after t control steps (t * ``Task.control_period`` simulation steps).
    The traced objects (``Task.trace``: the sites, bodies and sensors the cost names), keyed
    by name as in ``mjx.Data``: ``site_xpos[name] (T+1, 3)``, ``site_xmat[name] (T+1, 3, 3)``,
    ``xpos[name] (T+1, 3)``, ``xquat[name] (T+1, 4)``, ``sensordata[name] (T+1, dim)``, and
    each distance term's smallest signed distance ``distance[name] (T+1,)`` and each contact
    term's quantity ``contact[name] (T+1,)`` (``[[cost.contact]]``).
    """

    qpos: Any
    qvel: Any
    controls: Any
    body_pos: Any
    site_xpos: Mapping[str, Any] = {}
    site_xmat: Mapping[str, Any] = {}
    xpos: Mapping[str, Any] = {}
    xquat: Mapping[str, Any] = {}
    sensordata: Mapping[str, Any] = {}
    distance: Mapping[str, Any] = {}
    contact: Mapping[str, Any] = {}


# ``cost(traj)`` or ``cost(traj, params)``: a JAX function of a Trajectory returning a scalar.
CostFn = Callable[..., Any]
# ``feasible(traj)`` or ``feasible(traj, params)``: a JAX function returning a boolean scalar.
FeasibleFn = Callable[..., Any]


def _default_param(name: str, what: str) -> property:
    """A read-only view of run-time parameter ``name``'s default (``Task.params``)."""
    return property(lambda self: self.params[name], doc=f"{what}: ``params[{name!r}]``'s default.")


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """An immutable planning problem on an MJCF scene. Build with ``make_task``/``load_task``.

    Arrays are float64 numpy on the host; the rollout casts them to the JAX default dtype.
    ``decision_actuators`` are the actuators the planner controls (nu of them); all others
    are held at ``ctrl_fixed``. ``ctrl_lower``/``ctrl_upper`` (nu,) are the decision
    actuators' ctrlrange (+-inf where unlimited). ``ctrl0`` (T, nu) is the nominal control
    sequence, the planner's first mean. ``horizon`` counts control steps, each held for
    ``control_period`` MJCF timesteps: the rollouts look ``horizon * control_period`` simulation
    steps ahead, and their states (and so the cost) are those at the control steps.
    ``randomization`` (a ``randomize.Randomization``, or None) makes the rollout plan over R
    model variants (``mjx_mppi.tasks._randomize``).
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
    qpos_lower: np.ndarray
    qpos_upper: np.ndarray
    qvel_lower: np.ndarray
    qvel_upper: np.ndarray
    body_id: int
    obstacles: ObstacleSpec | None
    custom_cost: CostFn | None
    terms: tuple[cost_terms.CostTerm, ...]  # one per named term
    trace: cost_terms.Trace  # what a rollout records for the cost
    params: Mapping[
        str, np.ndarray
    ]  # default run-time parameters (targets, weights, mocap poses, custom)
    source: str
    control_period: int = 1  # simulation steps each control is held for (rollouts and plants)
    randomization: Randomization | None = None
    custom_feasible: FeasibleFn | None = None
    # Solver options of the planning model ([planner.model], checks.planning_model): the
    # rollouts step planning_mj_model; the plants (C MuJoCo, MJX) step mj_model as written.
    planning_options: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    # The quadratic cost's vectors are run-time parameters (``params``); these read their defaults.
    qpos_target = _default_param("qpos_target", "q* (nq,)")
    qvel_target = _default_param("qvel_target", "v* (nv,)")
    qpos_weight = _default_param("qpos_weight", "W_q (nq,)")
    qvel_weight = _default_param("qvel_weight", "W_v (nv,)")
    terminal_qpos_weight = _default_param("terminal_qpos_weight", "W_qT (nq,)")
    terminal_qvel_weight = _default_param("terminal_qvel_weight", "W_vT (nv,)")
    control_weight = _default_param("control_weight", "R (nu,)")

    @property
    def nu(self) -> int:
        """Number of decision actuators."""
        return int(self.decision_actuators.size)

    @property
    def num_decisions(self) -> int:
        """m = T * nu, the dimension of the decision variable u."""
        return self.horizon * self.nu

    @property
    def mjx_model(self):
        """The MJX model of the JAX backend (built on first use, so constructing a task
        compiles nothing)."""
        return self.mjx_model_for("jax")

    @functools.cached_property
    def planning_mj_model(self) -> mujoco.MjModel:
        """The model the rollouts step: ``mj_model`` with the ``planning_options`` (a task
        file's ``[planner.model]`` solver settings) set, ``mj_model`` itself without them."""
        return checks.with_planning_options(self.mj_model, self.planning_options)

    def mjx_model_for(
        self, backend: str = "jax", graph_mode: str | None = None, *, plant: bool = False
    ):
        """The MJX model for ``backend`` ("jax" or "warp", ``mjx_mppi.tasks._backend``; Warp in
        ``graph_mode``) of the planning model (``planning_mj_model``), or with ``plant`` of the
        MJCF as written (the MJX plant's), built once per backend and mode; a model the backend
        cannot step is a one-line ``TaskError`` (``model_check`` checked the JAX backend's
        rules at load)."""
        if backend not in backends.BACKENDS:
            raise HyperparameterError(
                f"backend must be one of {list(backends.BACKENDS)} here, got {backend!r} (a "
                "planner resolves 'auto' to one of them: Planner(...).execution.backend)"
            )
        key = (backend, graph_mode, plant or not self.planning_options)
        if key not in self._mjx_models:
            model = self.mj_model if plant else self.planning_mj_model
            self._mjx_models[key] = (
                model_check.put_model(model, self.source)
                if backend == "jax"
                else backends.put_warp_model(model, graph_mode, self.source)
            )
        return self._mjx_models[key]

    @functools.cached_property
    def _mjx_models(self) -> dict:
        """(backend, graph mode) -> MJX model, filled by ``mjx_model_for``."""
        return {}

    @functools.cached_property
    def cost(self) -> CostFn:
        """``cost(traj, params)``: the custom cost if one was given, else ``builtin_cost``.
        Traceable; returns a scalar."""
        custom = self.custom_cost
        if custom is None:
            return self.builtin_cost
        return custom if validate.accepts(custom, 2) else (lambda traj, params: custom(traj))

    @functools.cached_property
    def builtin_cost(self) -> CostFn:
        """``cost(traj, params)``: the quadratic cost plus the named terms (module docstring)."""
        terms = self.terms

        def cost(traj: Trajectory, params):
            return quadratic_cost(traj, params) + cost_terms.terms_cost(terms, traj, params)

        return cost

    @functools.cached_property
    def feasible(self) -> FeasibleFn:
        """``feasible(traj, params)``: the task's own constraint (``make_task(feasible=...)``),
        True where it has none. The bounds and obstacles are checked by the rollout on every
        simulation step besides. Traceable; returns a boolean scalar."""
        custom = self.custom_feasible
        if custom is None:
            return lambda traj, params: jnp.asarray(True)
        return custom if validate.accepts(custom, 2) else (lambda traj, params: custom(traj))

    def check_params(self, values: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """``values`` (name -> array) checked against ``params``: known names, the same shapes,
        finite; ``TaskError`` naming the parameter. Returns float64 arrays."""
        if not isinstance(values, Mapping):
            raise TaskError(f"params must map parameter names to arrays, got {values!r}")
        out = {}
        for name, value in values.items():
            if name not in self.params:
                raise TaskError(
                    f"unknown task parameter {name!r}; the task's parameters are "
                    f"{cost_terms.describe(self.params)}"
                )
            array = validate.real_array(value)
            shape = np.shape(self.params[name])
            if array is None or array.shape != shape or not np.isfinite(array).all():
                got = (
                    "not numeric"
                    if array is None
                    else f"shape {array.shape}"
                    if array.shape != shape
                    else f"non-finite values {array.reshape(-1).tolist()}"
                )
                raise TaskError(
                    f"task parameter {name!r} must be a finite array of shape {shape}, got {got}"
                )
            out[name] = array
        return out

    @property
    def is_quadratic(self) -> bool:
        """The cost is the quadratic qpos/qvel/control cost alone (no custom cost, no terms)."""
        return self.custom_cost is None and not self.terms

    def full_controls(self, controls):
        """Decision controls ``(..., nu)`` -> the full ``ctrl`` vector ``(..., model.nu)``, the
        fixed actuators at ``ctrl_fixed``. Traceable (a JAX array out)."""
        controls = jnp.asarray(controls)
        dtype = jnp.result_type(controls.dtype, float)
        full = jnp.broadcast_to(
            jnp.asarray(self.ctrl_fixed, dtype), (*controls.shape[:-1], self.mj_model.nu)
        )
        return full.at[..., jnp.asarray(self.decision_actuators)].set(controls.astype(dtype))

    def applied_controls(self, controls):
        """Decision controls ``(..., nu)`` as the plant receives them: clipped to the ctrlrange
        under ``control_bounds = "clip"``, unchanged under ``"reject"`` (where a sample outside
        is infeasible instead). Traceable."""
        if self.control_bounds != "clip":
            return controls
        dtype = jnp.result_type(float)
        return jnp.clip(
            controls, jnp.asarray(self.ctrl_lower, dtype), jnp.asarray(self.ctrl_upper, dtype)
        )

    def host_ctrl(self, controls) -> np.ndarray:
        """Decision controls ``(..., nu)`` -> C MuJoCo's ``ctrl`` ``(..., model.nu)``, float64 on
        the host (no device call: a plant loop's), as the rollout applies them
        (``applied_controls``, ``full_controls``)."""
        decision = np.asarray(controls, np.float64)
        full = np.broadcast_to(
            np.asarray(self.ctrl_fixed, np.float64), (*decision.shape[:-1], self.mj_model.nu)
        ).copy()
        full[..., self.decision_actuators] = (
            np.clip(decision, self.ctrl_lower, self.ctrl_upper)
            if self.control_bounds == "clip"
            else decision
        )
        return full

    def plant_controls(self, controls) -> np.ndarray:
        """Decision controls ``(..., T, nu)`` -> C MuJoCo's ``ctrl`` rows ``(..., T *
        control_period, model.nu)``, float64 on the host (``host_ctrl``), each held for a
        control period."""
        return np.repeat(self.host_ctrl(controls), self.control_period, axis=-2)

    def __repr__(self) -> str:
        """A one-line description: name, horizon, nu, control mode, obstacle count."""
        return (
            f"Task({self.name!r}, horizon={self.horizon}, nu={self.nu}, "
            f"control_bounds={self.control_bounds!r}, obstacles="
            f"{0 if self.obstacles is None else len(self.obstacles.obstacle_geoms)})"
        )


def quadratic_cost(traj: Trajectory, params):
    """The quadratic cost (module docstring) of a ``Trajectory``, its vectors read from
    ``params``."""
    dq = traj.qpos[1:] - params["qpos_target"]
    dv = traj.qvel[1:] - params["qvel_target"]
    running = jnp.sum(dq**2 * params["qpos_weight"]) + jnp.sum(dv**2 * params["qvel_weight"])
    terminal = jnp.sum(dq[-1] ** 2 * params["terminal_qpos_weight"]) + jnp.sum(
        dv[-1] ** 2 * params["terminal_qvel_weight"]
    )
    return running + terminal + jnp.sum(traj.controls**2 * params["control_weight"])


def _obstacles(mj_model, body, geoms, prefixes, margin, start_qpos, where: str):
    """(the model to roll out, the ``ObstacleSpec`` or None) for the obstacle fields; a start
    state (qpos (nq,)) closer to an obstacle than the margin is refused: it is infeasible, as
    every later state would be."""
    geoms = checks.names(geoms, "obstacle_geoms", where)
    prefixes = checks.names(prefixes, "obstacle_prefixes", where)
    if not validate.is_number(margin) or not math.isfinite(margin) or margin < 0:
        raise TaskError(f"{where}: obstacles.margin must be a finite number >= 0, got {margin!r}")
    if not (geoms or prefixes):
        return mj_model, None
    from mjx_mppi.tasks import _collision as collision

    try:
        spec = collision.resolve_obstacles(mj_model, body, geoms, prefixes, margin=float(margin))
    except TaskError as exc:
        raise TaskError(f"{where}: {exc}") from None
    model = collision.prepare_collision_model(mj_model, spec)
    data = mujoco.MjData(model)
    data.qpos[:] = start_qpos
    mujoco.mj_kinematics(model, data)
    distance, robot, obstacle = collision.closest_pair(model, data, spec)
    if distance < spec.margin:
        geom = lambda g: mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}"
        raise TaskError(
            f"{where}: the start state is infeasible: robot geom {geom(robot)!r} is {distance:.3g} "
            "from "
            f"obstacle {geom(obstacle)!r} ({'inside it' if distance < 0 else 'within the margin'}; "
            f"obstacles.margin = {spec.margin:g}); move start.qpos clear of the obstacles"
        )
    return model, spec


def _check_arguments(mj_model, control_bounds, cost, vectors, where: str, where_model: str) -> None:
    """The scalar arguments of ``make_task`` and the model's actuators."""
    unknown = sorted(set(vectors) - set(COST_VECTORS) - set(BOUND_VECTORS))
    if unknown:
        raise TaskError(
            f"{where}: unknown argument {unknown[0]!r}; cost and bound vectors are "
            f"{list(COST_VECTORS + BOUND_VECTORS)}"
        )
    if control_bounds not in CONTROL_BOUND_MODES:
        raise TaskError(
            f"{where}: bounds.controls must be one of {list(CONTROL_BOUND_MODES)}, got "
            f"{control_bounds!r}"
        )
    if cost is not None and not callable(cost):
        raise TaskError(
            f"{where}: cost must be a function of a Trajectory returning a scalar, got {cost!r}"
        )
    if mj_model.nu == 0:
        raise TaskError(
            f"{where_model}: the model has no actuators, so there is nothing to plan; add an "
            "<actuator> (e.g. <motor joint=... ctrlrange=...>)"
        )


def _cost_terms(mj_model, costs, sites, bodies, joints, distances, contacts, params, where: str):
    """(the named terms, every run-time parameter): the ``[cost]`` vectors, the terms' targets
    and weights, the mocap poses and a custom cost's own ``params``."""
    terms, term_params = cost_terms.parse_terms(
        mj_model,
        {
            "site": sites,
            "body": bodies,
            "joint": joints,
            "distance": distances,
            "contact": contacts,
        },
        where,
    )
    builtin = {**costs, **term_params, **cost_terms.mocap_params(mj_model)}
    return terms, {**builtin, **cost_terms.check_user_params(params, builtin, where)}


def make_task(
    model: str | Path | mujoco.MjModel,
    *,
    horizon: int | None = None,
    horizon_seconds: float | None = None,
    control_period: int = 1,
    body: str | None = None,
    backend: str | None = None,
    fixed_controls: Mapping[str, float] | None = None,
    qpos0: Sequence[float] | None = None,
    qvel0: Sequence[float] | None = None,
    ctrl0: Sequence[float] | None = None,
    control_bounds: str = "reject",
    obstacle_geoms: Sequence[str] | None = None,
    obstacle_prefixes: Sequence[str] | None = None,
    obstacle_margin: float = 0.0,
    cost: CostFn | None = None,
    feasible: FeasibleFn | None = None,
    sites: Sequence[Mapping[str, Any]] | None = None,
    bodies: Sequence[Mapping[str, Any]] | None = None,
    joints: Sequence[Mapping[str, Any]] | None = None,
    distances: Sequence[Mapping[str, Any]] | None = None,
    contacts: Sequence[Mapping[str, Any]] | None = None,
    trace: Mapping[str, Sequence[str]] | None = None,
    params: Mapping[str, Any] | None = None,
    name: str | None = None,
    source: str = "make_task",
    randomize: Mapping[str, Any] | None = None,
    planning_model: Mapping[str, Any] | None = None,
    **vectors: Sequence[float] | float | None,
) -> Task:
    """Build a task from an MJCF path (or a compiled ``mujoco.MjModel``) and Python values, or
    from a task definition: an object with ``model``, ``horizon`` and ``cost`` attributes and
    any of these keywords as attributes (``mjx_mppi.tasks._protocol``; keywords given here win).

    ``vectors`` are the cost terms ``COST_VECTORS`` (``qpos_target``, ``qpos_weight``, ...,
    ``control_weight`` (nu,)) and the state bounds ``BOUND_VECTORS`` (nq,) / (nv,), lists or
    scalars (broadcast). ``fixed_controls`` maps actuator names to values they are held at
    (e.g. a constant forward speed); the other actuators are the decision variables. (MuJoCo
    rejects a zero-width ctrlrange, so a fixed actuator is declared here, not in the MJCF.)
    ``ctrl0`` is the nominal control sequence ((nu,) held over the horizon, or (T, nu); inside
    the ctrlrange under ``"reject"``). Defaults: start at the model's ``qpos0`` at rest, nominal
    controls
    zero (moved into the ctrlrange), targets and weights zero, bounds infinite,
    ``control_bounds="reject"``.
    ``sites``/``bodies``/``joints``/``distances``/``contacts`` are named cost terms, lists of
    dicts as in a task file's ``[[cost.site]]`` / ``[[cost.distance]]`` / ``[[cost.contact]]``
    (``mjx_mppi.tasks._terms``).
    ``cost`` replaces the whole cost with a JAX function
    ``cost(traj)`` or ``cost(traj, params)`` of a ``Trajectory`` returning a scalar; ``trace``
    (``{"sites": [...], "bodies": [...], "sensors": [...]}``) names what else it reads, ``params``
    its
    own run-time arrays. ``feasible(traj)`` or ``feasible(traj, params)`` (a JAX function returning
    a boolean scalar) adds a constraint: a sample for which it is False is infeasible (weight
    zero, counted as ``"task constraint"``). ``horizon`` is T in control steps, or
    ``horizon_seconds`` a whole number of
    control periods; ``control_period`` (>= 1) the simulation steps each control is held for.
    ``randomize`` is a task file's ``[randomize]`` section as a dict
    (``mjx_mppi.tasks._randomize``): plan
    over R model variants. ``planning_model`` (a task file's ``[planner.model]``: iterations,
    ls_iterations, tolerance, ls_tolerance, solver) sets solver options of the model the rollouts
    step, not of the plant's (``Task.planning_mj_model``). ``backend`` (default ``"jax"``; a task
    file's ``[planner] backend``) is the MJX backend the model is checked for
    (``model_check.check_mjx_support``; MuJoCo Warp steps models MJX's JAX step cannot;
    ``"auto"``: the JAX step's rules, or Warp's where only Warp simulates the model). Raises
    ``TaskError`` naming the field (``_checked``: what else is refused).
    """
    if protocol.is_definition(model):
        given = {k: v for k, v in locals().items() if k not in ("model", "vectors")}
        defaults = {k: p.default for k, p in inspect.signature(make_task).parameters.items()}
        changed = {k: v for k, v in given.items() if v is not defaults[k]}
        return make_task(
            model.model, **protocol.definition_arguments(model, {**changed, **vectors}, defaults)
        )
    mj_model, where_model = model_check.load_model(model, source)
    where = source
    _check_arguments(mj_model, control_bounds, cost, vectors, where, where_model)
    if feasible is not None and not callable(feasible):
        raise TaskError(
            f"{where}: feasible must be a function of a Trajectory returning a boolean scalar, "
            f"got {feasible!r}"
        )
    horizon = checks.horizon(mj_model, horizon, horizon_seconds, control_period, where)
    controls = checks.controls(mj_model, fixed_controls, where)
    nq, nv, nu = mj_model.nq, mj_model.nv, controls["decision_actuators"].size
    start_qpos = (
        mj_model.qpos0.copy()
        if qpos0 is None
        else checks.start_quaternions(
            mj_model, checks.vector(qpos0, nq, "qpos0", where, default=None), f"{where}: start.qpos"
        )
    )
    start_qvel = checks.vector(qvel0, nv, "qvel0", where, default=0.0)
    costs = checks.cost_vectors(vectors, nq, nv, nu, where)
    bounds = checks.bounds(vectors, start_qpos, start_qvel, where)
    body_id = checks.body_id(mj_model, body, where)
    terms, task_params = _cost_terms(
        mj_model, costs, sites, bodies, joints, distances, contacts, params, where
    )
    mj_model, obstacles = _obstacles(
        mj_model, body, obstacle_geoms, obstacle_prefixes, obstacle_margin, start_qpos, where
    )
    mj_model = model_check.check_mjx_support(
        mj_model, where_model, model_check.model_backend(backend, where)
    )
    return _checked(
        Task(
            name=name or (Path(where_model).stem if isinstance(model, (str, Path)) else "task"),
            mj_model=mj_model,
            horizon=horizon,
            control_period=int(control_period),
            qpos0=start_qpos,
            qvel0=start_qvel,
            control_bounds=control_bounds,
            ctrl0=validate.control_sequence(
                f"{where}: start.ctrl",
                ctrl0,
                horizon,
                controls["ctrl_lower"],
                controls["ctrl_upper"],
                reject=control_bounds == "reject",
                error=TaskError,
            ),
            **controls,
            **bounds,
            body_id=body_id,
            obstacles=obstacles,
            custom_cost=cost,
            terms=terms,
            trace=cost_terms.make_trace(mj_model, terms, trace, where),
            params=task_params,
            source=where,
            custom_feasible=feasible,
            randomization=parse_randomization(mj_model, randomize, where),
            planning_options=checks.planning_model(planning_model, where),
        )
    )


def _checked(task: Task) -> Task:
    """``task`` once the nominal controls simulate (``model_check.check_nominal``) and a custom
    cost returns a real scalar per sample (``check_cost``, traced once). Before it, make_task
    refused a start inside an obstacle (``_obstacles``) and a free or ball joint's start
    quaternion of norm 0 (a non-zero one is scaled to unit length, as MuJoCo does when it
    steps: ``task_checks.start_quaternions``)."""
    fixed = [
        task.mj_model.actuator(int(i)).name
        for i in np.setdiff1d(np.arange(task.mj_model.nu), task.decision_actuators)
    ]
    held = ", ".join(f"{n} = {task.ctrl_fixed[task.mj_model.actuator(n).id]:g}" for n in fixed)
    fix = (
        f"lower fixed_controls ({held}), the timestep or the actuator gains"
        if fixed
        else "lower the timestep or the actuator gains, or change start.ctrl or the start state"
    )
    model_check.check_nominal(
        task.mj_model, task.qpos0, task.qvel0, task.plant_controls(task.ctrl0), task.source, fix
    )
    check_cost(task)
    check_feasible(task)
    return task


def check_cost(task: Task) -> None:
    """Trace ``task.cost`` once on abstract arrays of a rollout's shapes (``jax.eval_shape``:
    nothing runs or compiles) and refuse, in one line, a cost that fails to trace or does not
    return a real scalar per sample (``TaskError``). The built-in cost is not checked."""
    if task.custom_cost is None:
        return
    out = _traced(task, task.cost, "cost")
    kind = np.dtype(out.dtype) if isinstance(out, jax.ShapeDtypeStruct) else None
    if (
        kind is None
        or out.shape != ()
        or not (np.issubdtype(kind, np.floating) or np.issubdtype(kind, np.integer))
    ):
        got = f"shape {out.shape} {kind}" if kind is not None else f"a {type(out).__name__}"
        raise TaskError(
            f"{task.source}: the cost must return a real scalar per sample (one Trajectory in, a "
            "float of "
            f"shape () out), got {got}; reduce it over the horizon (e.g. jnp.sum) and return a "
            "real number"
        )


def check_feasible(task: Task) -> None:
    """``check_cost`` for the task's own constraint: it must trace and return a boolean scalar."""
    if task.custom_feasible is None:
        return
    out = _traced(task, task.feasible, "feasible")
    if not isinstance(out, jax.ShapeDtypeStruct) or out.shape != () or out.dtype != np.bool_:
        got = (
            f"shape {out.shape} {out.dtype}"
            if isinstance(out, jax.ShapeDtypeStruct)
            else f"a {type(out).__name__}"
        )
        raise TaskError(
            f"{task.source}: feasible must return a boolean scalar per sample (one Trajectory in, "
            "a bool "
            f"of shape () out), got {got}; reduce it over the horizon (e.g. jnp.all(traj.qpos[:, "
            "0] > 0))"
        )


def _traced(task: Task, fn, what: str):
    """``fn(traj, params)`` evaluated abstractly on a rollout's shapes (``jax.eval_shape``); an
    error it raises becomes one ``TaskError`` line naming ``what``."""
    dtype, states = jnp.result_type(float), task.horizon + 1
    data = mujoco.MjData(task.mj_model)
    mujoco.mj_forward(task.mj_model, data)
    observed = cost_terms.observe(task.mj_model, task.trace, data)
    spec = lambda *shape: jax.ShapeDtypeStruct(shape, dtype)
    traj = Trajectory(
        spec(states, task.mj_model.nq),
        spec(states, task.mj_model.nv),
        spec(task.horizon, task.nu),
        spec(states, 3),
        **{k: {n: spec(states, *np.shape(v)) for n, v in d.items()} for k, d in observed.items()},
    )
    params = {k: spec(*np.shape(v)) for k, v in task.params.items()}
    try:
        return jax.eval_shape(fn, traj, params)
    except Exception as exc:  # the user's function: any error it raises becomes one line naming it
        message = " ".join(str(exc).split())[:300]
        raise TaskError(
            f"{task.source}: the {what} failed when traced on a Trajectory of the rollout's shapes "
            f"({type(exc).__name__}: {message}); fix the {what} function (traced names go in "
            "trace=)"
        ) from None
