"""Multi-step MPPI as preconditioned gradient descent on the free energy (Algorithm 1).

The planner is a set of pure functions in the style of optax: ``init(...) -> PlannerState``,
``update(state) -> (state, IterationInfo)`` for one iteration, ``optimize(state)`` for up to
K updates with the stationarity stopping rule ``||grad F_hat||_P <= tol`` (Theorem 1) inside
one jitted ``while_loop``, and ``step(state, qpos, qvel) -> (controls, state, StepInfo)``
for one receding-horizon step (K-loop, plan choice and warm start in one compiled call);
``replan(state, qpos, qvel, shift)`` for a planner beside the plant (the warm start by the time
elapsed first, then the K-loop and the plan choice) and ``action(controls, t)`` to read a plan
at a time (``mjx_mppi.mpc.AsyncPlanner``, docs/guide/realtime.md). ``plan()`` is the open-loop
host convenience. Options that set shapes (sample count, K,
logged samples, the algorithm and its step-size policy) are closed over; continuous
hyperparameters (temperature, step size, tolerance, the algorithm's own) and the family's
(sigma) live in the state as arrays, so they can be swept without recompiling. The family is
read from the state only.

Each update samples, rolls out, weights and hands the evaluated ``Batch`` to the algorithm
(``mjx_mppi.core.algorithms``), whose ``update`` moves theta; for the paper's ``MPPI`` that is
``theta <- theta - eta P grad_F_hat`` with ``grad_F_hat = -tau sum_j wbar_j score(u_j)``
(eq. pgd_sampled). With spline knots (``SamplingConfig.knots``) theta lives on the knots and
every rollout, plan and reported mean is the controls ``u = B k`` (``mjx_mppi.core._splines``);
per-step (default) B = I.

Control bounds. Under ``controls = "reject"`` (the paper's indicator) a sample outside the
control box is infeasible: zero weight. Under ``"clip"`` each sample (each knot, with knots) is
clipped to the box before it is rolled out, scored or handed to the update, the mean is
projected back into the box after every move (the P-metric projection: a clip per element, P
being diagonal) and at init and warm start, and every plan, mean and applied control reported
is ``clip(B k)``: a cubic spline's overshoot between knots in the box is clipped where it is
applied. So the mean and the applied controls never leave the box. This is projected descent
on the clipped samples' free energy, not the paper's: the score is evaluated at the clipped
sample, as the MJX planners hydrax and judo average clipped samples.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError, TaskError
from mjx_mppi.core import _arguments as arguments
from mjx_mppi.core import _free_energy as fe
from mjx_mppi.core import _sizes as sizes
from mjx_mppi.core import _step_size as steps
from mjx_mppi.core._config import ExecutionConfig, SamplingConfig, check_seed
from mjx_mppi.core._deadline import IterationBudget
from mjx_mppi.core._plan import Plan
from mjx_mppi.core._splines import ControlMap, make_control_map
from mjx_mppi.core._types import (
    NO_FEASIBLE_SAMPLE,
    NON_FINITE_UPDATE,
    OK,
    Hyperparams,
    IterationInfo,
    PlanChoice,
    PlannerState,
    PlanResult,
    StepInfo,
    logged_trace,
)
from mjx_mppi.core.algorithms._base import Algorithm, Batch
from mjx_mppi.core.algorithms._mppi import MPPI
from mjx_mppi.sim import _devices as devices
from mjx_mppi.sim._rollout import checked_inputs, make_rollout, violation_counts
from mjx_mppi.tasks import _backend as backends
from mjx_mppi.tasks import _model_check as model_check
from mjx_mppi.tasks import _terms as terms
from mjx_mppi.tasks._task import Task

# Above this many decision variables the (m, m) tilted covariance is not formed for the
# optional curvature diagnostic (only the adaptive policy needs it); L_hat is then NaN.
_MAX_CURVATURE_DIAGNOSTIC_DIM = 512


def _configs(algorithm, sampling, execution):
    """The three configs, each checked for its type; ``Settings`` (or the deprecated flat
    ``PlannerConfig``: an object with ``planner_configs()``) in the algorithm's place is split."""
    if hasattr(algorithm, "planner_configs") and sampling is None and execution is None:
        algorithm, sampling, execution = algorithm.planner_configs()
    algorithm = MPPI() if algorithm is None else algorithm
    sampling = SamplingConfig() if sampling is None else sampling
    execution = ExecutionConfig() if execution is None else execution
    for name, value, kind in (
        ("algorithm", algorithm, Algorithm),
        ("sampling", sampling, SamplingConfig),
        ("execution", execution, ExecutionConfig),
    ):
        if not isinstance(value, kind):
            raise HyperparameterError(
                f"{name} must be a {kind.__name__}, got {type(value).__name__}"
            )
    return algorithm, sampling, execution


def _resolved_backend(task: Task, execution: ExecutionConfig, custom_rollout: bool):
    """(``execution`` with ``backend = "auto"`` replaced by the backend chosen for ``task``
    here, the reason of the backend in use): ``model_check.choose_backend``; a ``graph_mode``
    where auto picks MJX-JAX is refused with that reason; a Warp run under JAX's default GPU
    preallocation gets a ``PreallocationWarning`` (``backends.check_preallocation``)."""
    if custom_rollout:
        backend = "jax" if execution.backend == "auto" else execution.backend
        return dataclasses.replace(execution, backend=backend), "a custom rollout (no MJX step)"
    if execution.backend != "auto":
        reason = f"backend = {execution.backend!r} was asked for"
    else:
        backend, why = model_check.choose_backend(
            task.planning_mj_model,
            randomized=task.randomization is not None,
            shard_samples=execution.shard_samples,
            contact_terms=bool(task.trace.contacts),
        )
        if backend == "jax" and execution.graph_mode is not None:
            raise HyperparameterError(
                f"graph_mode ({execution.graph_mode!r}) applies to MJX-Warp, but backend = "
                f"'auto' chose MJX-JAX here ({why}); set backend = 'warp' or drop graph_mode"
            )
        execution, reason = dataclasses.replace(execution, backend=backend), f"auto: {why}"
    if execution.backend == "warp":
        backends.check_preallocation()
    return execution, reason


class Planner:
    """Free-energy preconditioned gradient descent on a task (Algorithm 1).

    ``Planner(task, algorithm, sampling, execution)`` validates and closes over everything that
    sets shapes; the pure functions ``update``, ``optimize``, ``choose``, ``warm_start`` and
    ``step`` are jitted once per planner and own their compiled programs. Defaults: the paper's
    ``MPPI()``, ``SamplingConfig()`` and ``ExecutionConfig()``. ``Planner(task, settings)``
    takes the three from a ``Settings`` (a task file's ``[planner]`` table: ``load_settings``).

    ``family`` replaces the family the algorithm samples from (see ``mjx_mppi.core``'s
    families; over ``sampling.knots`` decision steps when set, else T); it is the family
    ``init`` puts into a new state, after which the state's family is the one used.
    ``rollout`` replaces the MJX rollout with another batched, unjitted function
    ``(controls (N, T, nu), qpos0, qvel0, params) -> Rollout`` (``params`` may be left out) of
    the same dynamics (for example a hand-written JAX model of a linear scene, as the paper's
    figure script uses for speed).
    """

    def __init__(
        self,
        task: Task,
        algorithm: Algorithm | None = None,
        sampling: SamplingConfig | None = None,
        execution: ExecutionConfig | None = None,
        *,
        family=None,
        rollout=None,
    ):
        """Validate the configs against ``task`` (``HyperparameterError``) and jit the pure
        functions."""
        if not isinstance(task, Task):
            raise TaskError(
                f"Planner needs a Task (from load_task or make_task), got {type(task).__name__}"
            )
        algorithm, sampling, execution = _configs(algorithm, sampling, execution)
        execution, self.backend_reason = _resolved_backend(task, execution, rollout is not None)
        if execution.logged_samples > sampling.num_samples:
            raise HyperparameterError(
                f"logged_samples ({execution.logged_samples}) cannot exceed num_samples "
                f"({sampling.num_samples})"
            )
        self._controls = make_control_map(sampling.spline, sampling.knots, task.horizon)
        decision_steps = self._controls.num_knots
        sigma = algorithm.sigma_array(decision_steps, task.nu)
        dtype = jnp.result_type(float)
        algorithm.check_dtype(dtype)
        sampling.check_dtype(dtype)
        algorithm.check_task(task)
        # The rollouts' (and lipschitz's Hessian's) memory, before any array.
        sizes.check_planner(task, sampling, execution, hessian=algorithm.step_policy == "lipschitz")
        self.task, self.algorithm, self.sampling, self.execution = (
            task,
            algorithm,
            sampling,
            execution,
        )
        self._family = family or algorithm.make_family(
            sigma, decision_steps, task.nu, sampling.antithetic
        )
        algorithm.check_family(self._family)
        # controls = "clip": every sample is clipped to the control box before it is scored or
        # enters the update, and the mean is projected back after every move (module docstring).
        self._box = (
            (np.asarray(task.ctrl_lower), np.asarray(task.ctrl_upper))
            if task.control_bounds == "clip"
            else None
        )
        if self._box is not None and not hasattr(self._family, "with_mean"):
            raise HyperparameterError(
                f"the family {type(self._family).__name__} has no with_mean(theta, mean) method, "
                'which controls = "clip" needs to keep the mean in the control box; add one (it '
                'returns theta with the mean replaced) or use controls = "reject"'
            )
        if getattr(self._family, "antithetic", False) and sampling.num_samples % 2:
            raise HyperparameterError(
                "num_samples must be even with an antithetic family (pairs mu +- eps), got "
                f"{sampling.num_samples}"
            )
        self._sample_sharding = self._replicated = None
        if execution.shard_samples:
            self._sample_sharding, self._replicated = devices.sample_shardings(sampling.num_samples)
        if rollout is not None and not validate.accepts(
            rollout, 4
        ):  # written before run-time parameters
            rollout = (lambda f: lambda controls, qpos0, qvel0, params: f(controls, qpos0, qvel0))(
                rollout
            )
        self._batched = (
            rollout
            if rollout is not None
            else make_rollout(task, execution.backend, graph_mode=execution.graph_mode).batched
        )
        self._rollout = jax.jit(self._batched)
        # Each public compiled call checks its arguments on the host first (core._arguments):
        # a state of another task, a plant state of the wrong shape or a NaN is one line,
        # never an exception from inside MJX or a recompilation.
        self._template: PlannerState | None = None
        self._signature: tuple | None = None
        checked_state = {"state": self._checked_state}
        plant = {"qpos": self._plant_check("qpos"), "qvel": self._plant_check("qvel")}
        self.make_state = arguments.Checked(
            self._make_state,
            jax.jit(self._make_state, out_shardings=self._replicated)
            if execution.shard_samples
            else jax.jit(self._make_state),
            self._make_state_checks(),
        )
        self.update = arguments.Checked(self._update, jax.jit(self._update), checked_state)
        self.optimize = arguments.Checked(
            self._optimize,
            jax.jit(self._optimize, static_argnames="num_iterations"),
            {
                **checked_state,
                "num_iterations": self._checked_iterations,
                "max_steps": lambda value: arguments.count("max_steps", value, 0),
            },
        )
        self.choose = arguments.Checked(self._choose, jax.jit(self._choose), checked_state)
        self.warm_start = arguments.Checked(
            self._warm_start,
            jax.jit(self._warm_start),
            {
                **checked_state,
                "shift": lambda v: (
                    None
                    if v is None
                    else arguments.scalar("shift", v, "control steps to shift by", minimum=0.0)
                ),
            },
        )
        # step and replan replace the state's start with the plant's: only the plant's is
        # checked.
        plant_call = {
            "state": lambda v: self._checked_state(v, check_start=False),
            **plant,
            "max_steps": lambda value: arguments.count("max_steps", value, 1),
        }
        self.step = arguments.Checked(self._step, jax.jit(self._step), plant_call)
        self.replan = arguments.Checked(
            self._replan,
            jax.jit(self._replan),
            {
                **plant_call,
                "shift": lambda v: arguments.scalar(
                    "shift", v, "control steps since the state's plan started", minimum=0.0
                ),
            },
        )
        self.action = arguments.Checked(
            self._action,
            jax.jit(self._action, static_argnames="smooth"),
            {
                "controls": self._checked_controls,
                "t": lambda v: arguments.scalar("t", v, "seconds from the plan's start"),
                "smooth": lambda v: validate.flag("smooth", v),
            },
        )
        self.local_lipschitz = arguments.Checked(
            self._local_lipschitz, jax.jit(self._local_lipschitz), checked_state
        )
        self._step_rule: tuple[float, float | None] | None = None

    # -- argument checks (core._arguments) --------------------------------------------------

    def _state_template(self) -> PlannerState:
        """The shapes and dtypes of a state of this planner (``jax.eval_shape`` of init: traced
        once, nothing compiled)."""
        if self._template is None:
            task, dtype = self.task, jnp.result_type(float)
            self._template = jax.eval_shape(
                self._make_state,
                jax.ShapeDtypeStruct((task.horizon, task.nu), dtype),
                jax.eval_shape(jax.random.key, 0),
                jax.ShapeDtypeStruct((), dtype),
                jax.ShapeDtypeStruct((task.mj_model.nq,), dtype),
                jax.ShapeDtypeStruct((task.mj_model.nv,), dtype),
                self._params(),
            )
        return self._template

    def _checked_state(self, value, name: str = "state", *, check_start: bool = True):
        """``value`` if it is a state of this planner (``arguments.state``)."""
        template = self._state_template()
        if self._signature is None:
            self._signature = arguments.signature(template)
        arguments.state(
            template,
            value,
            self.task.name,
            name,
            expected=self._signature,
            check_start=check_start,
        )
        return value

    def _plant_check(self, name: str):
        """The check of the plant's ``qpos`` or ``qvel`` handed to ``step``."""
        model = self.task.mj_model
        length, size = (model.nq, "nq") if name == "qpos" else (model.nv, "nv")
        what = f"the plant's {name}: {size} = {length} for task {self.task.name!r}"
        return lambda value: arguments.plant_vector(
            name, value, length, what, jnp.result_type(float)
        )

    def _checked_controls(self, value):
        """A plan's controls (T, nu), as ``step`` and ``replan`` return them."""
        shape = (self.task.horizon, self.task.nu)
        if arguments.traced(value) or (
            hasattr(value, "shape") and tuple(value.shape) == shape and value.dtype.kind == "f"
        ):
            return value
        array = validate.real_array(value) if isinstance(value, (list, tuple)) else None
        if array is None or array.shape != shape:
            raise HyperparameterError(
                f"controls must be a plan's controls, a real array of shape {shape} (the first "
                f"value of step or replan), got {arguments.describe(value)}"
            )
        return array.astype(jnp.result_type(float))

    def _checked_iterations(self, value):
        """``num_iterations`` of ``optimize``: None (K) or an integer >= 1 whose diagnostics
        buffer fits in memory."""
        value = arguments.count("num_iterations", value, 1)
        if value is not None:
            sizes.check_iterations(self.task, self.sampling, self.execution, value)
        return value

    def _make_state_checks(self) -> dict:
        """The checks of ``make_state``'s arguments (shapes and dtypes; values where known)."""
        task, model = self.task, self.task.mj_model

        def mean(value):
            shape = (task.horizon, task.nu)
            ok = hasattr(value, "shape") and tuple(value.shape) == shape
            real = ok and (
                np.issubdtype(value.dtype, np.floating) or np.issubdtype(value.dtype, np.integer)
            )
            if not real:
                raise HyperparameterError(
                    f"mean must be a real array of shape {shape} (the horizon by the decision "
                    f"actuators; init() also takes (nu,) or a list), got "
                    f"{arguments.describe(value)}"
                )
            return value

        def key(value):
            dtype = getattr(value, "dtype", None)
            if dtype is None or not jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
                raise HyperparameterError(
                    "key must be a PRNG key (jax.random.key(seed)), got "
                    f"{arguments.describe(value)}"
                )
            return value

        def step_size(value):
            if arguments.traced(value):
                return value
            scalar = validate.is_number(value) or (
                hasattr(value, "dtype") and np.shape(value) == () and value.dtype.kind in "fiu"
            )
            if not scalar or not np.isfinite(np.asarray(value, float)):
                raise HyperparameterError(
                    f"step_size must be a finite scalar (eta), got {arguments.describe(value)}"
                )
            return value

        def params(value):
            if value is None:
                return value
            names = set(task.params)
            if not isinstance(value, dict) or set(value) != names:
                got = sorted(value) if isinstance(value, dict) else arguments.describe(value)
                raise HyperparameterError(
                    "params must be None (the task's) or a dict of every task parameter "
                    f"{sorted(names)}, got {got}"
                )
            return value

        dtype = jnp.result_type(float)
        return {
            "mean": mean,
            "key": key,
            "step_size": step_size,
            "qpos0": lambda v: arguments.plant_vector(
                "qpos0", v, model.nq, f"nq = {model.nq}", dtype
            ),
            "qvel0": lambda v: arguments.plant_vector(
                "qvel0", v, model.nv, f"nv = {model.nv}", dtype
            ),
            "params": params,
        }

    def _in_box(self, decisions):
        """Decisions (..., K, nu) clipped to the control box under ``controls = "clip"`` (each
        knot is a control); unchanged under ``"reject"``. Traceable."""
        if self._box is None:
            return decisions
        lower, upper = (jnp.asarray(b, decisions.dtype) for b in self._box)
        return jnp.clip(decisions, lower, upper)

    def _project(self, family, theta):
        """``theta`` with its mean in the control box under ``controls = "clip"`` (the P-metric
        projection: P is diagonal, so it is a clip per element); unchanged under ``"reject"``."""
        if self._box is None:
            return theta
        return family.with_mean(theta, self._in_box(family.mean(theta)))

    def _applied(self, decisions):
        """Decisions (..., K, nu) -> the controls (..., T, nu) the plant receives: ``B k``, then
        clipped under ``controls = "clip"`` (a cubic spline's overshoot between in-box knots)."""
        return self.task.applied_controls(self._controls.to_controls(decisions))

    @property
    def control_map(self) -> ControlMap:
        """``u = B k``: the knots (the decision steps of theta) to the controls (T, nu)."""
        return self._controls

    @property
    def sample_sharding(self):
        """The ``NamedSharding`` of the sample axis (None unless ``shard_samples``)."""
        return self._sample_sharding

    def _constant_step(self) -> tuple[float, float | None]:
        """(eta, L_Sigma or None) of the algorithm's constant step, computed once
        (``Algorithm.constant_step``, ``mjx_mppi.core._step_size``)."""
        if self._step_rule is None:
            task = self.task
            sigma_sq = self._family.covariance(
                self._family.init(jnp.zeros((self._controls.num_knots, task.nu)))
            )
            self._step_rule = self.algorithm.constant_step(
                steps.StepRules(task, sigma_sq, self._rollout, self._controls)
            )
        return self._step_rule

    def rollout(self, controls, qpos0=None, qvel0=None, params=None):
        """The planner's rollout of ``controls`` (N, T, nu) from ``qpos0``/``qvel0`` (default the
        task's start) with the task's parameters, ``params`` replacing some: a ``Rollout``."""
        return self._rollout(
            *checked_inputs(self.task, controls, qpos0, qvel0), self._params(params)
        )

    def _params(self, params=None) -> dict:
        """The task's parameters with ``params`` (name -> array, validated) replacing some."""
        return terms.cast_params(
            {**self.task.params, **self.task.check_params(params or {})}, jnp.result_type(float)
        )

    @property
    def control_period_s(self) -> float:
        """The control period in seconds: the MJCF timestep times ``Task.control_period``."""
        return float(self.task.mj_model.opt.timestep) * self.task.control_period

    def make_plan(self, controls, start: float = 0.0) -> Plan:
        """The host ``Plan`` of ``controls`` (T, nu) (``step``'s or ``replan``'s first value)
        whose first control takes effect at ``start`` (seconds, the caller's clock): read it at
        any time with ``plan.action(t)`` (numpy, no device call)."""
        controls = np.asarray(self._checked_controls(controls), np.float64)
        start = arguments.scalar("start", start, "the time the plan's first control applies")
        spline = self._controls
        return Plan(
            controls=controls,
            start=start,
            period=self.control_period_s,
            spline=spline.spline,
            knot_times=None if spline.per_step else np.asarray(spline.knot_times),
            lower=None if self._box is None else self._box[0],
            upper=None if self._box is None else self._box[1],
        )

    def iteration_budget(self) -> IterationBudget | None:
        """A fresh ``IterationBudget`` for ``sampling.deadline_ms`` (None without a deadline):
        ``budget.next()`` is the ``max_steps`` of the next ``step``/``replan``, ``record(n,
        seconds)`` its measured time."""
        deadline = self.sampling.deadline_ms
        if deadline is None:
            return None
        return IterationBudget(deadline / 1000.0, self.sampling.iterations)

    @property
    def lipschitz(self) -> float | None:
        """L_Sigma of the ``lipschitz`` / ``diameter`` policies (None for the others)."""
        return self._constant_step()[1]

    # -- pure functions --------------------------------------------------------------------

    def _make_state(self, mean, key, step_size, qpos0, qvel0, params=None) -> PlannerState:
        """The pure init (``make_state``, jitted): mean (T, nu), a PRNG key, the constant step
        size eta, qpos0 (nq,), qvel0 (nv,) and the task's parameters (a dict of arrays; None:
        the task's defaults), all arrays, so it vmaps over any of them."""
        dtype = jnp.result_type(float)
        hyper = Hyperparams(
            temperature=jnp.asarray(self.algorithm.temperature, dtype),
            step_size=jnp.asarray(step_size, dtype),
            tolerance=jnp.asarray(self.sampling.tolerance, dtype),
            rule=self.algorithm.hyperparams(dtype),
        )
        # The knots (the mean at the knot times), in the control box under controls = "clip".
        mean = self._in_box(self._controls.fit(jnp.asarray(mean, dtype)))
        return PlannerState(
            theta=self._family.init(mean),
            family=self._family,
            hyper=hyper,
            key=key,
            qpos0=jnp.asarray(qpos0, dtype),
            qvel0=jnp.asarray(qvel0, dtype),
            params=terms.cast_params(self.task.params if params is None else params, dtype),
            best_controls=mean,
            best_cost=jnp.asarray(jnp.inf, dtype),
            iteration=jnp.asarray(0, jnp.int32),
            converged=jnp.asarray(False),
        )

    def init(
        self, mean=None, *, seed: int | None = None, qpos0=None, qvel0=None, params=None
    ) -> PlannerState:
        """The planner state at iteration 0 around ``mean`` ((T, nu), or (nu,) held over the
        horizon; default the task's nominal ``ctrl0``, zeros unless its file's ``[start] ctrl``
        says otherwise), its rollouts starting at ``qpos0`` (nq,) / ``qvel0`` (nv,) (default the
        task's start), the PRNG seeded with ``seed`` (default the config's), the task's
        parameters with ``params`` (name -> array) replacing some. With knots, theta starts at
        the mean's values at the knot times. Validated on the host; under ``controls = "reject"``
        a mean outside the control box is allowed (experiments start outside C), under
        ``"clip"`` it is projected into the box."""
        task = self.task
        mean = (
            task.ctrl0
            if mean is None
            else validate.control_sequence(
                "initial mean", mean, task.horizon, task.ctrl_lower, task.ctrl_upper, reject=False
            )
        )
        qpos0 = task.qpos0 if qpos0 is None else validate.vector("qpos0", qpos0, task.mj_model.nq)
        qvel0 = task.qvel0 if qvel0 is None else validate.vector("qvel0", qvel0, task.mj_model.nv)
        key = jax.random.key(self.sampling.seed if seed is None else check_seed(seed))
        return self.make_state(
            mean, key, self._constant_step()[0], qpos0, qvel0, self._params(params)
        )

    def with_params(self, state: PlannerState, params) -> PlannerState:
        """``state`` with some run-time parameters replaced (name -> array of the same shape,
        e.g. ``{"site.fingertip.target": [0.1, 0.2, 0.0]}`` or ``{"mocap_pos": ...}``): a moved
        goal or a new weight, with nothing recompiled. Validated on the host (``TaskError``)."""
        self._checked_state(state)
        changed = terms.cast_params(self.task.check_params(params), jnp.result_type(float))
        if self._replicated is not None:
            # The state's other arrays are replicated over the devices (make_state's
            # out_shardings); a parameter of another sharding would recompile the step.
            changed = jax.device_put(changed, self._replicated)
        return state._replace(params={**state.params, **changed})

    def _rollout_samples(self, state: PlannerState, samples, mean):
        """Rollouts of the samples (N, K, nu) and the mean (K, nu), as controls ``B k``: (sample
        Rollout, mean Rollout)."""
        samples, mean = self._controls.to_controls(samples), self._controls.to_controls(mean)
        if self._sample_sharding is None:
            # The mean rides along as one extra rollout: its cost is a diagnostic and a candidate
            # plan.
            out = self._batched(
                jnp.concatenate([samples, mean[None]]), state.qpos0, state.qvel0, state.params
            )
            return jax.tree.map(lambda x: x[:-1], out), jax.tree.map(lambda x: x[-1], out)
        # Only the rollouts are split across devices along N (N+1 would not divide). Their
        # results are gathered once, and everything after them (weights, gradient,
        # diagnostics: O(N m) work) runs replicated on every device: one all-gather instead
        # of a cross-device reduction per sum.
        split = jax.lax.with_sharding_constraint(samples, self._sample_sharding)
        sample_out = jax.lax.with_sharding_constraint(
            self._batched(split, state.qpos0, state.qvel0, state.params), self._replicated
        )
        mean_out = jax.tree.map(
            lambda x: x[0], self._batched(mean[None], state.qpos0, state.qvel0, state.params)
        )
        return sample_out, mean_out

    def _curvature(self, state: PlannerState, weights, samples, dtype):
        """``L_hat`` of this iteration's tilted covariance where the algorithm needs it or the
        curvature diagnostic asks (and the decisions are few enough); NaN otherwise."""
        wanted = (
            self.execution.curvature_diagnostic and samples[0].size <= _MAX_CURVATURE_DIAGNOSTIC_DIM
        )
        if self.algorithm.needs_curvature or wanted:
            return steps.curvature_estimate(weights, samples, state.family.covariance(state.theta))
        return jnp.asarray(jnp.nan, dtype)

    def _update(self, state: PlannerState) -> tuple[PlannerState, IterationInfo]:
        """One iteration of Algorithm 1: sample, roll out, weight, and the algorithm's step."""
        family, tau = state.family, state.hyper.temperature
        key, sample_key, log_key = jax.random.split(state.key, 3)
        mean = family.mean(state.theta)
        samples = self._in_box(family.sample(state.theta, sample_key, self.sampling.num_samples))
        sample_out, mean_out = self._rollout_samples(state, samples, mean)
        cost, feasible = sample_out.cost, sample_out.feasible

        log_w = fe.log_weights(cost, feasible, tau)
        gibbs = fe.normalized_weights(log_w)
        any_feasible = jnp.any(feasible)
        batch = Batch(
            samples=samples,
            cost=cost,
            feasible=feasible,
            gibbs=gibbs,
            mean_cost=mean_out.cost,
            mean_feasible=mean_out.feasible,
            lipschitz_estimate=self._curvature(state, gibbs, samples, cost.dtype),
        )
        stepped, weights, grad_norm, step_size = self.algorithm.update(
            state.theta, family, batch, state.hyper
        )
        stepped = self._project(family, stepped)
        finite_step = jnp.all(jnp.array([jnp.isfinite(x).all() for x in jax.tree.leaves(stepped)]))
        accept = any_feasible & finite_step
        theta = jax.tree.map(lambda new, old: jnp.where(accept, new, old), stepped, state.theta)
        status = jnp.where(
            any_feasible, jnp.where(finite_step, OK, NON_FINITE_UPDATE), NO_FEASIBLE_SAMPLE
        )

        masked = jnp.where(feasible, cost, jnp.inf)
        best = jnp.argmin(masked)
        candidates = jnp.stack(
            [masked[best], jnp.where(mean_out.feasible, mean_out.cost, jnp.inf), state.best_cost]
        )
        which = jnp.argmin(candidates)
        info = IterationInfo(
            free_energy=fe.free_energy(log_w, tau),
            mean_cost=mean_out.cost,
            mean_feasible=mean_out.feasible,
            best_sample_cost=masked[best],
            grad_norm=grad_norm,
            ess=fe.effective_sample_size(weights),
            acceptance=fe.acceptance_rate(feasible),
            step_size=step_size,
            lipschitz_estimate=batch.lipschitz_estimate,
            infeasible_samples=violation_counts(sample_out.violation),
            status=status.astype(jnp.int32),
            mean=self._applied(mean),
            **logged_trace(
                self.execution.logged_samples, log_key, weights, sample_out, feasible, mean_out
            ),
        )
        new_state = state._replace(
            theta=theta,
            key=key,
            best_controls=jnp.stack([samples[best], mean, state.best_controls])[which],
            best_cost=candidates[which],
            iteration=state.iteration + 1,
            converged=any_feasible & (grad_norm <= state.hyper.tolerance),
        )
        return new_state, info

    def _optimize(
        self, state: PlannerState, num_iterations=None, max_steps=None
    ) -> tuple[PlannerState, IterationInfo]:
        """Up to ``num_iterations`` (static, default K) updates, stopping once the rule is met.

        ``max_steps`` (traced, <= num_iterations) stops earlier without recompiling, so a long
        plan can run in equal chunks with host work (progress, recording) between them.
        Returns the final state and the per-iteration diagnostics, (num_iterations, ...)
        arrays of which the first ``state.iteration - start`` rows are filled (the rest zero).
        """
        limit = self.sampling.iterations if num_iterations is None else num_iterations
        bound = limit if max_steps is None else jnp.minimum(max_steps, limit)
        _, info_shape = jax.eval_shape(self._update, state)
        buffer = jax.tree.map(lambda s: jnp.zeros((limit, *s.shape), s.dtype), info_shape)
        start = state.iteration

        def cond(carry):
            state, _ = carry
            return (state.iteration - start < bound) & ~state.converged

        def body(carry):
            state, buffer = carry
            row = state.iteration - start
            state, info = self._update(state)
            buffer = jax.tree.map(lambda b, x: b.at[row].set(x), buffer, info)
            return state, buffer

        state = state._replace(converged=jnp.asarray(False))
        return jax.lax.while_loop(cond, body, (state, buffer))

    def _choose(self, state: PlannerState) -> PlanChoice:
        """Pick the plan (traceable). ``plan_choice="mean"``: the final mean, flagged
        infeasible when it is (Algorithm 1). ``"best"``: the final mean if feasible and no worse
        than the best feasible sample seen, else that sample; the mean if neither is feasible."""
        plans = self._applied(jnp.stack([state.family.mean(state.theta), state.best_controls]))
        out = self._batched(plans, state.qpos0, state.qvel0, state.params)
        mean_cost, mean_feasible = out.cost[0], out.feasible[0]
        if self.sampling.plan_choice == "mean":
            use_mean = jnp.asarray(True)
        else:
            use_mean = (mean_feasible & (mean_cost <= state.best_cost)) | ~jnp.isfinite(
                state.best_cost
            )
        return PlanChoice(
            controls=jnp.where(use_mean, plans[0], plans[1]),
            cost=jnp.where(use_mean, mean_cost, state.best_cost),
            feasible=jnp.where(use_mean, mean_feasible, True),
            from_mean=use_mean,
            body_pos=out.body_pos[jnp.where(use_mean, 0, 1)],
            qpos=out.qpos[jnp.where(use_mean, 0, 1)],
            mean=plans[0],
            mean_cost=mean_cost,
            mean_feasible=mean_feasible,
            best_cost=state.best_cost,
            best_controls=plans[1],
            best_body_pos=out.body_pos[1],
            best_qpos=out.qpos[1],
            mean_violation=out.violation[0].astype(jnp.int32),
        )

    def _local_lipschitz(self, state: PlannerState) -> jax.Array:
        """``L_hat = ||I - Sigma^-1/2 Cov_rho Sigma^-1/2||`` at the state's iterate, from one
        fresh batch of N samples weighted with the feasibility mask (the constrained tilt the
        closed-form L_Sigma ignores); a scalar, NaN above 512 decisions or with no feasible
        sample. The state is not changed (the batch uses the key the next update would)."""
        if (
            self._controls.num_knots * self.task.nu > _MAX_CURVATURE_DIAGNOSTIC_DIM
        ):  # decided before any rollout
            return jnp.asarray(jnp.nan, jnp.result_type(float))
        family, tau = state.family, state.hyper.temperature
        samples = family.sample(
            state.theta, jax.random.split(state.key, 3)[1], self.sampling.num_samples
        )
        sample_out, _ = self._rollout_samples(state, samples, family.mean(state.theta))
        weights = fe.normalized_weights(fe.log_weights(sample_out.cost, sample_out.feasible, tau))
        estimate = steps.curvature_estimate(weights, samples, family.covariance(state.theta))
        return jnp.where(jnp.any(sample_out.feasible), estimate, jnp.nan)

    def _warm_start(self, state: PlannerState, shift=None) -> PlannerState:
        """The next MPC problem's state: the family shifted one control step (``family.shift``:
        the new last step repeats the old last; with knots along ``ControlMap.shift``, the
        spline evaluated at the shifted knot times), or ``shift`` control steps (a real, traced:
        ``ControlMap.shift_by``), the old problem's best plan forgotten."""
        controls = self._controls
        if shift is not None:
            moved = state.family.shift(state.theta, lambda x: controls.shift_by(x, shift))
        elif controls.per_step:
            moved = state.family.shift(state.theta)
        else:
            moved = state.family.shift(state.theta, controls.shift)
        theta = self._project(state.family, moved)
        return state._replace(
            theta=theta,
            best_controls=state.family.mean(theta),
            best_cost=jnp.full_like(state.best_cost, jnp.inf),
            converged=jnp.asarray(False),
        )

    def _step(
        self, state: PlannerState, qpos, qvel, max_steps=None
    ) -> tuple[jax.Array, PlannerState, StepInfo]:
        """One receding-horizon step from the plant state qpos (nq,), qvel (nv,): the K-loop,
        the plan choice and the warm start. Returns the chosen controls (T, nu) (apply the
        first row), the warm-started state for the next step and the step's ``StepInfo``.
        ``max_steps`` (traced, 1..K) runs fewer updates without recompiling (a deadline:
        ``iteration_budget``)."""
        controls, solved, info = self._solve(state, qpos, qvel, max_steps)
        return controls, self._warm_start(solved), info

    def _replan(
        self, state: PlannerState, qpos, qvel, shift=0.0, max_steps=None
    ) -> tuple[jax.Array, PlannerState, StepInfo]:
        """A replan of a planner that runs beside the plant: the state's plan warm-started by
        ``shift`` control steps (a real >= 0: the time since that plan's start over the control
        period; ``ControlMap.shift_by``; 0 for the first), then the K-loop from the plant state
        and the plan choice. Returns the chosen controls (T, nu), the solved state (not
        warm-started: the next replan shifts it by the time that has passed by then) and the
        ``StepInfo``. With ``shift = 1`` every call, the sequence of plans is ``step``'s."""
        return self._solve(self._warm_start(state, shift), qpos, qvel, max_steps)

    def _solve(self, state: PlannerState, qpos, qvel, max_steps):
        """The K-loop from the plant state and the plan choice: (controls, solved, info)."""
        start = state._replace(
            qpos0=qpos.astype(state.qpos0.dtype), qvel0=qvel.astype(state.qvel0.dtype)
        )
        solved, diagnostics = self._optimize(start, max_steps=max_steps)
        info = self._summary(solved, diagnostics, solved.iteration - start.iteration)
        return info.choice.controls, solved, info

    def _action(self, controls, t, smooth: bool = False):
        """The control (nu,) of a plan's ``controls`` (T, nu) at ``t`` seconds from its start
        (``ControlMap.evaluate``: the control step containing t, or with ``smooth`` a linear or
        cubic spline at t; the first control before 0, the last after the horizon)."""
        at = jnp.reshape(t / self.control_period_s, (1,))
        if not smooth or self._controls.per_step:
            knots, steps_map = controls, make_control_map("zero", None, self.task.horizon)
            return steps_map.evaluate(knots, at)[0]
        values = self._controls.evaluate(self._controls.fit(controls), at, smooth=True)[0]
        return self.task.applied_controls(values)

    def _summary(
        self, state: PlannerState, diagnostics: IterationInfo, iterations, choose=None
    ) -> StepInfo:
        """The ``StepInfo`` of a run that ended in ``state``; traceable with the default
        ``choose`` (``_choose``), on the host with the jitted ``choose`` (``summarize``)."""
        return StepInfo(
            choice=(choose or self._choose)(state),
            diagnostics=diagnostics,
            iterations=jnp.asarray(iterations, jnp.int32),
            converged=state.converged,
        )

    # -- host convenience ------------------------------------------------------------------

    def summarize(
        self, state: PlannerState, diagnostics: IterationInfo, iterations: int
    ) -> StepInfo:
        """The ``StepInfo`` of a run that ended in ``state`` after ``iterations`` updates
        (diagnostics of any length: e.g. chunks of ``run_chunks`` joined on the host)."""
        self._checked_state(state)
        arguments.diagnostics(diagnostics)
        iterations = arguments.count("iterations", iterations, 0, optional=False)
        return self._summary(state, diagnostics, iterations, self.choose)

    def result(self, info: StepInfo, state: PlannerState) -> PlanResult:
        """The host ``PlanResult`` of ``info`` (one device transfer), carrying ``state``."""
        arguments.step_info(info)
        self._checked_state(state, check_start=False)
        return PlanResult.from_step(info, state)

    def run_chunks(
        self,
        state: PlannerState,
        *,
        chunk: int = 100,
        iterations: int | None = None,
        seconds: float | None = None,
    ):
        """Generator over ``optimize`` in chunks of at most ``chunk`` iterations (one compile).

        Yields ``(state, diagnostics)`` per chunk with diagnostics trimmed to the rows run;
        stops at ``iterations`` (default K) total or when the stopping rule is met. The result
        is bitwise that of one ``optimize`` call: the PRNG key lives in the state. With
        ``seconds``, the host gets control back about that often however slow an iteration is
        (a caller that must answer a signal): the first two chunks run at most 10 iterations
        (the first includes the compilation, so the second is the one timed), and each later
        one as many as the last timed chunk ran in ``seconds`` (the count is an input of the
        compiled loop, so nothing recompiles).
        """
        self._checked_state(state)
        chunk = arguments.count("chunk", chunk, 1, optional=False)
        iterations = arguments.count("iterations", iterations, 1)
        if seconds is not None:
            seconds = validate.finite("seconds", seconds, positive=True)
        total = self.sampling.iterations if iterations is None else iterations
        chunk = max(1, min(chunk, total))
        sizes.check_iterations(self.task, self.sampling, self.execution, chunk)
        return self._chunks(state, chunk, total, seconds)

    def _chunks(self, state: PlannerState, chunk: int, total: int, seconds: float | None):
        """The generator of ``run_chunks`` (its arguments checked)."""
        done, steps_next = 0, chunk if seconds is None else min(chunk, 10)
        while done < total:
            start, started = int(state.iteration), time.perf_counter()
            state, diagnostics = self.optimize(
                state, num_iterations=chunk, max_steps=min(steps_next, total - done)
            )
            ran = int(state.iteration) - start
            done += ran
            if seconds is not None and ran > 0 and done > ran:  # the first chunk compiled
                per_iteration = (time.perf_counter() - started) / ran
                steps_next = max(1, min(chunk, int(seconds / max(per_iteration, 1e-9))))
            yield state, jax.tree.map(lambda x: np.asarray(x)[:ran], diagnostics)
            if bool(state.converged):
                return

    def plan(
        self, mean=None, *, seed: int | None = None, state: PlannerState | None = None
    ) -> PlanResult:
        """Up to K iterations from ``mean`` (T, nu) (default the task's nominal ``ctrl0``) or from
        a given ``state``: one call of ``step`` (the program an MPC episode on the C plant runs,
        so a plan and an episode compile once between them). The result's ``state`` is warm-started
        for the
        next receding-horizon step; to keep iterating on the same problem, use ``optimize``."""
        sizes.check_iterations(self.task, self.sampling, self.execution, self.sampling.iterations)
        if state is None:
            state = self.init(mean, seed=seed)
        elif mean is not None or seed is not None:
            raise HyperparameterError(
                "plan takes a mean and seed or a state, not both: the state already holds its "
                "mean and PRNG key; drop mean/seed, or make the state with init(mean, seed=...)"
            )
        _, next_state, info = self.step(state, np.asarray(state.qpos0), np.asarray(state.qvel0))
        return self.result(info, next_state)
