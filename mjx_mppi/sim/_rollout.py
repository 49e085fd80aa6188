"""Batched MJX rollouts: control sequences in, states, costs and feasibility out.

``make_rollout(task)`` returns ``jit(vmap(scan(mjx.step)))``: one compiled program per task and
batch shape, with no host synchronisation inside. Feasibility is the paper's hard constraint
set C (eq. weight_sample): a sample is infeasible if it leaves a control bound (under
``controls = "reject"``), a state bound at any step 1..T, produces a non-finite state, or
penetrates an obstacle (or, with the Warp backend, overflowed Warp's contact or constraint
buffers: ``mjx_mppi.tasks._backend``). Why a sample is infeasible is kept as a bit mask for
diagnostics.
With ``Task.control_period`` p > 1 each control is held for p simulation steps: the state
bounds, finiteness and obstacles are checked at every simulation state, the cost sees the states
at the control steps.

A task with a ``[randomize]`` section (``mjx_mppi.tasks._randomize``) rolls every sample out in each
of
its R model variants, in the same program (the variants' fields vmapped with ``in_axes`` on
the model): the sample's cost is the risk measure of its R costs, and it is feasible only if it
is feasible in every variant (``combine_variants``).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.tasks import _backend as backends
from mjx_mppi.tasks import _randomize as randomize
from mjx_mppi.tasks import _terms as terms
from mjx_mppi.tasks._task import Task, Trajectory

CONTROL_BOUND = 1
STATE_BOUND = 2
NON_FINITE = 4
COLLISION = 8
OVERFLOW = 16  # the Warp backend only (mjx_mppi.tasks._backend.capacity_overflow)
CONSTRAINT = 32  # the task's own feasible(traj, params) is False
VIOLATION_NAMES = {
    CONTROL_BOUND: "control bound",
    STATE_BOUND: "state bound",
    NON_FINITE: "non-finite state",
    COLLISION: "collision",
    OVERFLOW: "Warp buffer overflow",
    CONSTRAINT: "task constraint",
}


def violation_counts(violation):
    """Samples with each cause of infeasibility, (len(VIOLATION_NAMES),) int32 in its order,
    from the bit masks (N,) of a batch; a sample with several causes counts under each."""
    return jnp.stack([jnp.sum((violation & bit) != 0) for bit in VIOLATION_NAMES]).astype(jnp.int32)


class Rollout(NamedTuple):
    """Result of rolling out a batch of N control sequences over horizon T.

    qpos (N, T+1, nq), qvel (N, T+1, nv): states for steps 0..T (index 0 is the start).
    controls (N, T, nu): the decision controls as applied (clipped under ``"clip"``).
    body_pos (N, T+1, 3): world position of the task's body.
    obstacle_distance (N,): smallest robot-obstacle signed distance over steps 1..T (inf if the
    task has no obstacles).
    cost (N,): total cost; +inf where the rollout is not finite.
    violation (N,) int32: bit mask of ``CONTROL_BOUND | STATE_BOUND | NON_FINITE | COLLISION |
    OVERFLOW``.
    feasible (N,) bool: ``violation == 0``.
    traced_pos (N, T+1, P, 3): world positions of the traced sites, then bodies (``Task.trace``
    order, P of them; recordings draw their sample paths). ``None`` from a hand-written
    rollout that does not provide them.
    variant_cost (N, R), variant_feasible (N, R): each variant's cost and feasibility, for a
    task with R model variants (``mjx_mppi.tasks._randomize``), else None. There ``cost`` is their
    risk measure, ``feasible`` their AND, ``violation`` the OR of their masks,
    ``obstacle_distance`` their minimum, and the states and positions are the first variant's.
    """

    qpos: Any
    qvel: Any
    controls: Any
    body_pos: Any
    obstacle_distance: Any
    cost: Any
    violation: Any
    feasible: Any
    traced_pos: Any = None
    variant_cost: Any = None
    variant_feasible: Any = None


def traced_positions(trace, observed, num_states: int, dtype):
    """(T+1, P, 3) world positions of the traced sites, then bodies, from ``terms.observe``
    output stacked over the T+1 states ((T+1, 3) per name)."""
    paths = [observed["site_xpos"][n] for n in trace.sites] + [
        observed["xpos"][n] for n in trace.bodies
    ]
    return jnp.stack(paths, axis=1) if paths else jnp.zeros((num_states, 0, 3), dtype)


def mjx_step(task: Task, model, data, controls):
    """One MJX step of ``data`` under decision controls (nu,): ``(next data, applied controls)``.

    The controls are applied as the task says (``Task.applied_controls``) and assembled into
    the full ``ctrl`` (``Task.full_controls``); the rollout and the MJX plant both step here.
    """
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    applied = task.applied_controls(controls)
    step = _jitted_step() if getattr(model, "impl", mjx.Impl.JAX) == mjx.Impl.JAX else mjx.step
    return step(model, data.replace(ctrl=task.full_controls(applied))), applied


@functools.cache
def _jitted_step():
    """``mjx.step`` under one process-wide ``jax.jit``, for the JAX backend: JAX then traces MJX's
    step once per model layout and argument shapes, not once per program that steps it (a
    planner compiles several: the update, the plan choice, the report's rollouts, the local
    L_hat), so the later ones skip MJX's Python. XLA inlines the call: the programs compute the
    same.
    The Warp backend's step stays as MJX gives it."""
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    return jax.jit(mjx.step)


def mjx_control_step(task: Task, model, data, controls, watch):
    """One control step of an MJX plant: ``mjx_step`` ``Task.control_period`` times under the
    held decision controls (nu,); ``(next data, applied controls, code)``, ``code`` the first
    nonzero ``watch(data)`` (an int32 () per simulation step, 0: nothing wrong) over the
    simulation steps, else 0."""
    data, applied = mjx_step(task, model, data, controls)
    code = watch(data)
    if task.control_period > 1:

        def substep(_, carry):
            d, c = carry
            d = mjx_step(task, model, d, controls)[0]
            return d, jnp.where(c != 0, c, watch(d))

        data, code = jax.lax.fori_loop(1, task.control_period, substep, (data, code))
    return data, applied, code


def make_geometry(task: Task):
    """``geometry(data, variant=None) -> (body position (3,), obstacle distance ())`` for the
    kinematics in ``data`` (distance inf without obstacles), in the geometry of ``variant`` (a
    ``randomize.GeomVariant``) where given."""
    dtype = jnp.result_type(float)
    if task.obstacles is None:
        return lambda data, variant=None: (data.xpos[task.body_id], jnp.asarray(jnp.inf, dtype))
    from mjx_mppi.tasks._distance import make_min_distance

    min_distance = make_min_distance(task.mj_model, task.obstacles)
    return lambda data, variant=None: (data.xpos[task.body_id], min_distance(data, variant))


def with_params(task: Task, data, params):
    """``data`` with the mocap poses of ``params`` (unchanged for a model without mocap bodies)."""
    if task.mj_model.nmocap == 0:
        return data
    return data.replace(
        mocap_pos=params["mocap_pos"].astype(data.mocap_pos.dtype),
        mocap_quat=params["mocap_quat"].astype(data.mocap_quat.dtype),
    )


def _violation(task: Task, qpos, qvel, controls, cost, obstacle_distance, overflow):
    """(violation bit mask, finite) of one rollout; qpos (T+1, nq), qvel (T+1, nv), controls
    (T, nu) as sampled, cost (), obstacle_distance () over states 1..T, overflow () bool."""
    dtype = jnp.result_type(float)
    q_lo, q_hi = jnp.asarray(task.qpos_lower, dtype), jnp.asarray(task.qpos_upper, dtype)
    v_lo, v_hi = jnp.asarray(task.qvel_lower, dtype), jnp.asarray(task.qvel_upper, dtype)
    lower, upper = jnp.asarray(task.ctrl_lower, dtype), jnp.asarray(task.ctrl_upper, dtype)
    finite = jnp.isfinite(qpos).all() & jnp.isfinite(qvel).all() & jnp.isfinite(cost)
    out_of_bounds = (
        (qpos[1:] < q_lo).any()
        | (qpos[1:] > q_hi).any()
        | (qvel[1:] < v_lo).any()
        | (qvel[1:] > v_hi).any()
    )
    if task.control_bounds == "clip":
        control_violation = jnp.asarray(False)
    else:
        control_violation = (controls < lower).any() | (controls > upper).any()
    margin = task.obstacles.margin if task.obstacles is not None else 0.0
    collided = obstacle_distance < margin if task.obstacles is not None else jnp.asarray(False)
    violation = (
        control_violation.astype(jnp.int32) * CONTROL_BOUND
        + out_of_bounds.astype(jnp.int32) * STATE_BOUND
        + (~finite).astype(jnp.int32) * NON_FINITE
        + (collided & finite).astype(jnp.int32) * COLLISION
        + overflow.astype(jnp.int32) * OVERFLOW
    )
    return violation, finite


def _held(substep, period: int, first: bool):
    """One control step from ``substep`` ((data, u) -> (data, (qpos, qvel, applied, pos, dist,
    obs))): ``substep`` itself for period 1, else ``period`` substeps under the same u giving
    every substep's qpos, qvel and dist and the kinematics (pos, obs) of the first substep
    (``first``: they describe the pre-step state, the control step's own) or the last."""
    if period == 1:
        return substep

    def step(data, u):
        data, (qpos, qvel, applied, pos, dist, obs) = jax.lax.scan(
            lambda d, _: substep(d, u), data, None, length=period
        )
        at = 0 if first else -1
        return data, (qpos, qvel, applied[0], pos[at], dist, jax.tree.map(lambda x: x[at], obs))

    return step


def _states(start, period: int, qpos, qvel, dist):
    """The scanned states with the ``start`` data's first: (qpos (T+1, nq), qvel (T+1, nv) at
    the control steps, the same at every simulation state (T p + 1, ...), and dist (T p,) per
    simulation state). Constraints hold at every simulation state; the cost reads the states at
    the control steps."""
    if period == 1:
        sim_qpos, sim_qvel = qpos, qvel
    else:
        sim_qpos, sim_qvel = (x.reshape(-1, x.shape[-1]) for x in (qpos, qvel))
        qpos, qvel, dist = qpos[:, -1], qvel[:, -1], dist.reshape(-1)
    states = [
        jnp.concatenate([x0[None], x])
        for x0, x in (
            (start.qpos, qpos),
            (start.qvel, qvel),
            (start.qpos, sim_qpos),
            (start.qvel, sim_qvel),
        )
    ]
    return (*states, dist)


def make_single_rollout(
    task: Task, backend: str = "jax", *, graph_mode: str | None = None, worlds: int = 1
):
    """Roll out one control sequence: ``(T, nu) controls, qpos0 (nq,), qvel0 (nv,), params,
    variant=None -> Rollout`` (``params``: the task's run-time parameters, ``Task.params``).
    Fields of the returned ``Rollout`` have no leading batch axis. ``backend``
    (``mjx_mppi.tasks._backend``) steps it; with Warp, ``worlds`` is the size of the batch it will
    be
    vmapped over. ``variant`` (an ``(mjx.Model, randomize.GeomVariant)`` pair, one model
    variant of ``mjx_mppi.tasks._randomize``) replaces the task's MJX model and obstacle
    geometry."""
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    model = task.mjx_model_for(backend, graph_mode)
    template = backends.make_data(task.mj_model, model, backend, worlds)
    dtype = jnp.result_type(float)
    geometry = make_geometry(task)
    # With Euler and implicit integrators mjx.step runs forward dynamics once, at the current
    # state, before integrating: the body, site and geom poses (and sensors) it leaves in
    # `data` describe the pre-step state, so they are reused and only the final state needs
    # its own pass. RK4's last stage leaves them at an intermediate state, so there every
    # state gets its own pass.
    pre_step_valid = task.mj_model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4
    # Sensors and contact terms need the whole forward pass (collisions, constraint forces);
    # positions and orientations only the kinematics.
    refresh = mjx.forward if task.trace.sensors or task.trace.contacts else mjx.kinematics

    def rollout(controls, qpos0, qvel0, params, variant=None):
        m, geom = (model, None) if variant is None else variant

        def seen(data):
            pos, distance = geometry(data, geom)
            return pos, distance, terms.observe(task.mj_model, task.trace, data)

        def substep(data, u):
            data, applied = mjx_step(task, m, data, u)
            return data, (
                data.qpos,
                data.qvel,
                applied,
                *(seen(data) if pre_step_valid else seen(refresh(m, data))),
            )

        data = with_params(
            task, template.replace(qpos=qpos0.astype(dtype), qvel=qvel0.astype(dtype)), params
        )
        step = _held(substep, task.control_period, pre_step_valid)  # one control step
        final, (qpos, qvel, applied, pos, dist, obs) = jax.lax.scan(step, data, controls)
        qpos, qvel, sim_qpos, sim_qvel, dist = _states(data, task.control_period, qpos, qvel, dist)
        # pos[t], obs[t] describe state t (t = 0..T-1) with Euler, state t+1 with RK4 (dist[j]:
        # simulation state j); the missing end (the last state, or the start) gets its own pass.
        end = seen(refresh(m, final if pre_step_valid else data))
        join = (
            (lambda seq, x: jnp.concatenate([seq, x[None]]))
            if pre_step_valid
            else (lambda seq, x: jnp.concatenate([x[None], seq]))
        )
        pos = join(pos, end[0])
        obs = jax.tree.map(join, obs, end[2])
        dist = jnp.concatenate([dist[1:], end[1][None]]) if pre_step_valid else dist
        # dist covers simulation states 1..T period: the start state is not a decision.
        obstacle_distance = (
            jnp.min(dist) if task.obstacles is not None else jnp.asarray(jnp.inf, dtype)
        )
        traj = Trajectory(qpos, qvel, applied, pos, **obs)
        cost = task.cost(traj, params)
        violation, finite = _violation(
            task,
            sim_qpos,
            sim_qvel,
            controls,
            cost,
            obstacle_distance,
            backends.capacity_overflow(final),
        )
        if task.custom_feasible is not None:
            violation = (
                violation
                + (~jnp.asarray(task.feasible(traj, params), bool)).astype(jnp.int32) * CONSTRAINT
            )
        return Rollout(
            qpos=qpos,
            qvel=qvel,
            controls=applied,
            body_pos=pos,
            obstacle_distance=obstacle_distance,
            cost=jnp.where(finite, cost, jnp.inf),
            violation=violation,
            feasible=violation == 0,
            traced_pos=traced_positions(task.trace, obs, qpos.shape[0], dtype),
        )

    return rollout


def _start_vector(name: str, value, length: int):
    """A start vector checked on the host; under ``jax.vmap``/``jit`` (a tracer) only its shape and
    dtype can be checked, so a traced value passes through after that check."""
    if isinstance(value, jax.core.Tracer):
        if value.shape != (length,) or not jnp.issubdtype(value.dtype, jnp.floating):
            raise HyperparameterError(
                f"{name} must be a real vector of {length} numbers, got a traced "
                f"{value.dtype} array of shape {value.shape}; pass one value per coordinate"
            )
        return value
    return validate.vector(name, value, length)


def checked_inputs(task: Task, controls, qpos0=None, qvel0=None) -> tuple:
    """(controls (N, T, nu), qpos0 (nq,), qvel0 (nv,)) as arrays of the planner's float, checked
    on the host (``HyperparameterError`` naming the argument and the shape expected); None
    takes the task's start."""
    dtype = jnp.result_type(float)
    qpos0 = task.qpos0 if qpos0 is None else _start_vector("qpos0", qpos0, task.mj_model.nq)
    qvel0 = task.qvel0 if qvel0 is None else _start_vector("qvel0", qvel0, task.mj_model.nv)
    if not hasattr(controls, "dtype"):  # a list: its numbers (strings and booleans refused)
        controls = validate.real_array(controls)
        controls = np.zeros(0) if controls is None else controls
    shape, dtype_in = (task.horizon, task.nu), np.dtype(controls.dtype)
    real = np.issubdtype(dtype_in, np.floating) or np.issubdtype(dtype_in, np.integer)
    if np.ndim(controls) != 3 or np.shape(controls)[1:] != shape or not real:
        raise HyperparameterError(
            f"controls must be a real (N, {shape[0]}, {shape[1]}) array (N sequences of the "
            f"horizon's {shape[0]} steps by {shape[1]} decision actuators), got shape "
            f"{np.shape(controls)}"
        )
    return jnp.asarray(controls, dtype), jnp.asarray(qpos0, dtype), jnp.asarray(qvel0, dtype)


def make_rollout(task: Task, backend: str = "jax", *, graph_mode: str | None = None):
    """The batched, jitted rollout ``(N, T, nu) controls -> Rollout`` from the task's start,
    stepped by ``backend`` (``"jax"`` or ``"warp"``, ``mjx_mppi.tasks._backend``; ``"auto"``:
    the one ``model_check.choose_backend`` picks for the task here).

    Optional keyword arguments ``qpos0 (nq,)``, ``qvel0 (nv,)`` and ``params`` (a dict of the
    task's parameters, e.g. a moved target) change the start or the cost without recompiling.
    ``rollout.batched`` is the unjitted ``vmap`` ``(controls, qpos0, qvel0, params)`` for use
    inside other programs (the planner's update).
    """
    vmapped = {}
    spec = task.randomization
    if backend == "auto":
        from mjx_mppi.tasks._model_check import choose_backend

        backend = choose_backend(
            task.planning_mj_model,
            randomized=spec is not None,
            contact_terms=bool(task.trace.contacts),
        )[0]
    if task.trace.contacts and backend != "jax":
        raise HyperparameterError(
            f"{task.source}: [[cost.contact]] reads MJX-JAX's contact arrays (MuJoCo Warp keeps "
            f"its contacts in another layout), got backend = {backend!r}; use backend = 'jax' "
            "(or 'auto')"
        )
    if spec is not None and backend != "jax":
        raise HyperparameterError(
            f'{task.source}: [randomize] needs backend = "jax" (the model variants are '
            f"vmapped fields of one MJX model), got backend = {backend!r}; use the JAX backend"
        )
    task.mjx_model_for(
        backend, graph_mode
    )  # a backend that cannot step the model fails here, before tracing
    variants = None if spec is None else variant_batch(task)

    def batched(controls, qpos0, qvel0, params):
        # One single rollout per batch size N, read from the traced shape: Warp's data
        # template holds the contact pool of all N worlds. Built eagerly (its template and
        # constants are arrays, not tracers of the first program that asked), then reused.
        # MJX-JAX's rollout does not depend on the batch size: one per-sample rollout (one
        # jitted function, so traced once) serves every batch, the planner's N + 1 samples and
        # its plan choice's 2 candidates alike; Warp's data template holds N worlds' contacts.
        worlds = controls.shape[0] if backend == "warp" else 1
        if worlds not in vmapped:
            with jax.ensure_compile_time_eval():
                single = make_single_rollout(task, backend, graph_mode=graph_mode, worlds=worlds)
            if (
                variants is not None
            ):  # every sample in every variant: (N, R) rollouts, then one per sample
                single = robust_rollout(single, variants, spec)
            # jit: the per-sample rollout is traced once per rollout object, not once per program
            # that rolls out through it (a planner's update, plan choice, Lipschitz Hessian, local
            # L_hat); XLA inlines the call, so the compiled programs compute the same numbers.
            vmapped[worlds] = jax.vmap(jax.jit(single), in_axes=(0, None, None, None))
        return vmapped[worlds](controls, qpos0, qvel0, params)

    dtype = jnp.result_type(float)
    default_params = terms.cast_params(task.params, dtype)
    compiled = jax.jit(batched)

    def rollout(controls, qpos0=None, qvel0=None, params=None) -> Rollout:
        changed = {} if params is None else terms.cast_params(task.check_params(params), dtype)
        return compiled(
            *checked_inputs(task, controls, qpos0, qvel0), {**default_params, **changed}
        )

    rollout.batched = batched
    return rollout


def variant_batch(task: Task, *, seed: int | None = None, variants: int | None = None):
    """(the task's R model variants as one ``(mjx.Model, randomize.GeomVariant)`` pair with a
    leading R axis on the randomised fields, its ``in_axes`` tree), drawn from the task's
    ``[randomize]`` seed and count (or ``seed``/``variants``): what the rollout vmaps over."""
    spec = task.randomization
    host = randomize.variant_models(task.planning_mj_model, spec, seed=seed, variants=variants)
    model, axes = randomize.batch_model(task.mjx_model, host, spec)
    return (model, randomize.geometry(host, jnp.result_type(float))), (axes, 0)


def robust_rollout(single, variants, spec):
    """``(controls (T, nu), qpos0, qvel0, params) -> Rollout`` of one sample over the model
    variants: ``single`` (``make_single_rollout``'s) vmapped over ``variants`` (``variant_batch``'s
    pair of arrays and axes), the R rollouts combined by ``combine_variants``."""
    arrays, axes = variants
    over_variants = jax.vmap(single, in_axes=(None, None, None, None, axes))
    return lambda controls, qpos0, qvel0, params: combine_variants(
        over_variants(controls, qpos0, qvel0, params, arrays), spec
    )


def combine_variants(out: Rollout, spec) -> Rollout:
    """One sample's ``Rollout`` from its R per-variant rollouts (fields with a leading R axis):
    the cost is ``randomize.risk`` of the R costs, the sample is feasible only if it is in every
    variant (the violation masks OR-ed), the obstacle distance is the smallest; states and
    positions are the first variant's; ``variant_cost``/``variant_feasible`` (R,) keep each."""
    violation = jax.lax.reduce(out.violation, jnp.int32(0), jax.lax.bitwise_or, (0,))
    first = jax.tree.map(lambda x: x[0], out)
    return first._replace(
        cost=randomize.risk(out.cost, spec),
        violation=violation,
        feasible=violation == 0,
        obstacle_distance=jnp.min(out.obstacle_distance),
        variant_cost=out.cost,
        variant_feasible=out.feasible,
    )
