"""Receding-horizon MPC: plan with K inner iterations, apply the first control, warm-start.

Each MPC step plans from the plant's current state, applies the first control of the chosen
plan to the plant, and shifts the sampling mean one step (the new last step repeats the old
last). The loop ends when the goal is reached within a tolerance, at a step limit, or when no
feasible plan exists (the plant is then left where it is rather than driven on).

The plant is C MuJoCo on the task's MJCF by default (the "real" system, stepped on the host);
``plant="mjx"`` steps MJX instead, and the whole episode is then one compiled program.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi.errors import HyperparameterError
from mjx_mppi.planner import Planner, PlannerState

PLANTS = ("mujoco", "mjx")


@dataclasses.dataclass(frozen=True)
class MpcConfig:
    """Receding-horizon options, validated on construction (``HyperparameterError``).

    max_steps: the most MPC steps (plant steps).
    goal_tolerance: success when ``||q[goal_coordinates] - q*[goal_coordinates]|| <= tol``.
    goal_coordinates: qpos indices of the goal test (default: every qpos with a cost weight).
    plant: ``"mujoco"`` (C MuJoCo, default) or ``"mjx"`` (one compiled episode).
    """

    max_steps: int = 100
    goal_tolerance: float = 0.25
    goal_coordinates: Sequence[int] | None = None
    plant: str = "mujoco"

    def __post_init__(self):
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise HyperparameterError(f"max_steps must be an integer >= 1, got {self.max_steps!r}")
        tol = self.goal_tolerance
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not math.isfinite(tol) or tol < 0:
            raise HyperparameterError(f"goal_tolerance must be a finite number >= 0, got {tol!r}")
        if self.plant not in PLANTS:
            raise HyperparameterError(f"plant must be one of {list(PLANTS)}, got {self.plant!r}")
        coords = self.goal_coordinates
        if coords is not None and (
            isinstance(coords, (str, bytes))
            or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in coords)
            or not coords
        ):
            raise HyperparameterError(f"goal_coordinates must be a non-empty list of qpos indices, got {coords!r}")

    @classmethod
    def for_task(cls, task, **overrides) -> "MpcConfig":
        """The task file's ``[mpc]`` defaults with keyword overrides (None = keep)."""
        values = dict(task.mpc_defaults)
        fields = {f.name for f in dataclasses.fields(cls)}
        for key in overrides:
            if key not in fields:
                raise HyperparameterError(f"unknown MPC option {key!r}; options are {sorted(fields)}")
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)


class MpcResult(NamedTuple):
    """One closed-loop episode (S = MPC steps run), numpy on the host.

    qpos (S+1, nq), qvel (S+1, nv): the executed plant states; controls (S, nu): applied
    decision controls; body_pos (S+1, 3): executed path of the task's body; plan_cost (S,):
    cost of the chosen plan at each step; plan_feasible (S,); plan_body_pos (S, T+1, 3);
    acceptance (S,): mean sample acceptance over the step's iterations; iterations (S,);
    clearance (S,): robot-obstacle distance of each executed state 1..S (inf without
    obstacles); collisions: executed states with clearance below the margin; success: goal
    reached; reason: why the loop stopped; executed_cost: the task cost summed along the
    executed path; step_time (S,): wall time per step; wall_time: the episode without
    compilation and without the time spent in ``on_step``; compile_time: compilation plus
    one warm-up run of the K-loop (a planner that ran an episode before keeps its compiled
    step or episode and reports only that run, or nothing).
    """

    qpos: np.ndarray
    qvel: np.ndarray
    controls: np.ndarray
    body_pos: np.ndarray
    plan_cost: np.ndarray
    plan_feasible: np.ndarray
    plan_body_pos: np.ndarray
    acceptance: np.ndarray
    iterations: np.ndarray
    clearance: np.ndarray
    collisions: int
    success: bool
    reason: str
    executed_cost: float
    step_time: np.ndarray
    wall_time: float
    compile_time: float

    @property
    def steps(self) -> int:
        return len(self.controls)

    def metrics(self) -> dict[str, Any]:
        """The episode metrics of the paper's Table 1 and more, as plain numbers."""
        return {
            "steps": self.steps,
            "success": self.success,
            "reason": self.reason,
            "wall_time_s": self.wall_time,
            "compile_time_s": self.compile_time,
            "time_per_step_s": self.wall_time / max(self.steps, 1),
            "mean_acceptance": float(np.mean(self.acceptance)) if self.steps else 0.0,
            "average_plan_cost": float(np.mean(self.plan_cost)) if self.steps else math.nan,
            "executed_cost": self.executed_cost,
            "collisions": self.collisions,
            "min_clearance": float(np.min(self.clearance)) if self.steps else math.inf,
        }


class _StepRecord(NamedTuple):
    """What one C MuJoCo MPC step leaves behind (the state is the one after the step)."""

    qpos: np.ndarray
    qvel: np.ndarray
    control: np.ndarray
    body_pos: np.ndarray
    plan_cost: float
    plan_feasible: bool
    plan_body_pos: np.ndarray
    acceptance: float
    iterations: int
    clearance: float
    step_time: float


def warm_start(planner: Planner, state: PlannerState) -> PlannerState:
    """Shift the mean one step for the next MPC problem; forget the old problem's best plan."""
    theta = planner.family.shift(state.theta)
    return state._replace(
        theta=theta,
        best_controls=planner.family.mean(theta),
        best_cost=jnp.full_like(state.best_cost, jnp.inf),
        converged=jnp.asarray(False),
    )


def _mpc_step(planner: Planner):
    """One C-plant MPC step's device work as one compiled call: ``(state, qpos0, qvel0) ->
    (state after the K-loop, its diagnostics, the plan choice, updates run, the warm-started
    state for the next step)``. Measured on one H100 against the separate optimize / choose /
    warm-start calls and host reads it replaced (docs/mpc_step_h100.json, Dubins, N = 1024):
    15.95 -> 6.69 ms per K = 1 MPC step, 31.4 -> 22.8 ms per K = 10 step."""

    def step(state, qpos0, qvel0):
        state = state._replace(qpos0=qpos0, qvel0=qvel0)
        solved, diagnostics = planner._optimize(state)
        return solved, diagnostics, planner._choose(solved), solved.iteration - state.iteration, warm_start(planner, solved)

    return jax.jit(step)


def _goal_coordinates(task, config: MpcConfig) -> np.ndarray:
    coords = np.flatnonzero(task.qpos_weight > 0) if config.goal_coordinates is None else np.asarray(config.goal_coordinates)
    if coords.size == 0 or coords.max() >= task.mj_model.nq:
        raise HyperparameterError(
            f"goal_coordinates {coords.tolist()} must be qpos indices below nq = {task.mj_model.nq}; "
            "set [mpc] goal_coordinates or give the task a qpos cost weight"
        )
    return coords


def host_clearance(model: mujoco.MjModel, data: mujoco.MjData, spec) -> float:
    """Smallest robot-obstacle signed distance in C MuJoCo (``mj_geomDistance``), for the
    kinematics in ``data``; inf without obstacles."""
    if spec is None:
        return math.inf
    fromto = np.zeros(6)
    return min(
        mujoco.mj_geomDistance(model, data, g1, g2, 1e3, fromto) for g1 in spec.robot_geoms for g2 in spec.obstacle_geoms
    )


def run_mpc(
    planner: Planner,
    config: MpcConfig | None = None,
    *,
    seed: int | None = None,
    on_step: Callable[[int, Any, dict], None] | None = None,
) -> MpcResult:
    """Run one closed-loop episode of ``planner`` on its task's plant.

    ``on_step(step, plan_result, info)`` is called on the host after each MPC step (progress
    bars, recordings); ``info`` holds the executed path so far and the step's metrics.
    """
    task = planner.task
    config = config if config is not None else MpcConfig.for_task(task)
    if config.plant == "mjx":
        return _run_mpc_mjx(planner, config, seed=seed)
    coords = _goal_coordinates(task, config)
    model = task.mj_model
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
    mujoco.mj_forward(model, data)

    t0 = time.perf_counter()
    state = planner.initial_state(seed=seed)
    # Kept on the planner, so later episodes of the same planner reuse the compiled step.
    if "_compiled_mpc_step" not in planner.__dict__:
        planner.__dict__["_compiled_mpc_step"] = _mpc_step(planner)
    solve = planner.__dict__["_compiled_mpc_step"]
    # Compile the MPC step (K-loop, plan choice, warm start: one program) outside the timed episode.
    # (host arrays, as in the loop: device arrays of another placement would compile again there)
    jax.block_until_ready(solve(state, np.asarray(state.qpos0), np.asarray(state.qvel0)))
    compile_time = time.perf_counter() - t0

    start_qpos, start_qvel, start_pos = data.qpos.copy(), data.qvel.copy(), data.xpos[task.body_id].copy()
    dtype = np.dtype(state.qpos0.dtype)
    history: list[_StepRecord] = []
    callback_time = 0.0
    margin = task.obstacles.margin if task.obstacles is not None else 0.0
    reason, success = f"step limit ({config.max_steps}) reached", False
    episode_start = time.perf_counter()
    try:
        for step in range(config.max_steps):
            step_start = time.perf_counter()
            solved, diagnostics, choice, ran, shifted = solve(state, data.qpos.astype(dtype), data.qvel.astype(dtype))
            result = planner.finalize(solved, diagnostics, ran, choice)
            if not result.feasible:
                reason = f"no feasible plan at MPC step {step}: stopped instead of applying an infeasible control"
                break
            data.ctrl[:] = planner.full_controls(result.controls)[0]
            mujoco.mj_step(model, data)
            mujoco.mj_forward(model, data)  # kinematics of the new state, for its position and clearance
            record = _StepRecord(
                qpos=data.qpos.copy(),
                qvel=data.qvel.copy(),
                control=result.controls[0].copy(),
                body_pos=data.xpos[task.body_id].copy(),
                plan_cost=result.cost,
                plan_feasible=result.feasible,
                plan_body_pos=result.body_pos,
                acceptance=float(np.mean(result.diagnostics.acceptance)),
                iterations=result.iterations,
                clearance=host_clearance(model, data, task.obstacles),
                step_time=time.perf_counter() - step_start,
            )
            history.append(record)  # one append, so an interrupt never leaves ragged history
            if on_step is not None:
                callback_start = time.perf_counter()
                path = np.array([start_pos] + [r.body_pos for r in history])
                on_step(step, result, {"body_pos": path, "plan_cost": result.cost, "acceptance": record.acceptance,
                                       "solve_time": record.step_time, "clearance": record.clearance})
                # Progress bars and recordings are the caller's time, not the controller's.
                callback_time += time.perf_counter() - callback_start
            if not np.isfinite(data.qpos).all():
                reason = f"the plant state became non-finite at MPC step {step}"
                break
            if np.linalg.norm(data.qpos[coords] - task.qpos_target[coords]) <= config.goal_tolerance:
                reason, success = f"goal reached within {config.goal_tolerance} at MPC step {step}", True
                break
            state = shifted
    except KeyboardInterrupt:
        # Ctrl-C ends the episode cleanly: the steps done so far are returned (and recorded).
        reason = f"interrupted after {len(history)} MPC steps"
    wall_time = time.perf_counter() - episode_start - callback_time
    column = {field: [getattr(r, field) for r in history] for field in _StepRecord._fields}
    return _result(task, [start_qpos, *column["qpos"]], [start_qvel, *column["qvel"]], column["control"],
                   [start_pos, *column["body_pos"]], column["plan_cost"], column["plan_feasible"], column["plan_body_pos"],
                   column["acceptance"], column["iterations"], column["clearance"], margin, success, reason,
                   column["step_time"], wall_time, compile_time)


def _result(task, qpos, qvel, controls, body_pos, plan_cost, plan_feasible, plan_body, acceptance, iterations,
            clearance, margin, success, reason, step_time, wall_time, compile_time) -> MpcResult:
    from mjx_mppi.rollout import quadratic_cost
    from mjx_mppi.task import Trajectory

    qpos, qvel = np.array(qpos), np.array(qvel)
    controls = np.array(controls).reshape(-1, task.nu)
    clearance = np.array(clearance, np.float64)
    cost_fn = task.custom_cost or quadratic_cost(task)
    executed = float(cost_fn(Trajectory(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), controls=jnp.asarray(controls), body_pos=jnp.asarray(np.array(body_pos))))) if len(controls) else 0.0
    return MpcResult(
        qpos=qpos,
        qvel=qvel,
        controls=controls,
        body_pos=np.array(body_pos),
        plan_cost=np.array(plan_cost, np.float64),
        plan_feasible=np.array(plan_feasible, bool),
        plan_body_pos=np.array(plan_body).reshape(-1, task.horizon + 1, 3),
        acceptance=np.array(acceptance, np.float64),
        iterations=np.array(iterations, np.int64),
        clearance=clearance,
        collisions=int(np.sum(clearance < margin)),
        success=success,
        reason=reason,
        executed_cost=executed,
        step_time=np.array(step_time, np.float64),
        wall_time=wall_time,
        compile_time=compile_time,
    )


def _run_mpc_mjx(planner: Planner, config: MpcConfig, *, seed: int | None) -> MpcResult:
    """The whole episode as one compiled program: MJX plant, ``while_loop`` over MPC steps."""
    from mujoco import mjx

    task = planner.task
    coords = jnp.asarray(_goal_coordinates(task, config))
    model = task.mjx_model
    dtype = jnp.result_type(float)
    target = jnp.asarray(task.qpos_target, dtype)[coords]
    decision = jnp.asarray(task.decision_actuators)
    ctrl_fixed = jnp.asarray(task.ctrl_fixed, dtype)
    spec = task.obstacles
    max_steps = config.max_steps
    nq, nv, T = task.mj_model.nq, task.mj_model.nv, task.horizon

    if spec is not None:
        from mjx_mppi import collision

        min_distance = collision.make_min_distance(task.mj_model, spec)

    def clearance_of(data):
        if spec is None:
            return jnp.asarray(jnp.inf, dtype)
        return min_distance(mjx.kinematics(model, data))

    def episode(state, plant):
        buffers = dict(
            qpos=jnp.zeros((max_steps, nq), dtype),
            qvel=jnp.zeros((max_steps, nv), dtype),
            controls=jnp.zeros((max_steps, task.nu), dtype),
            body_pos=jnp.zeros((max_steps, 3), dtype),
            plan_cost=jnp.zeros((max_steps,), dtype),
            plan_feasible=jnp.zeros((max_steps,), bool),
            plan_body_pos=jnp.zeros((max_steps, T + 1, 3), dtype),
            acceptance=jnp.zeros((max_steps,), dtype),
            iterations=jnp.zeros((max_steps,), jnp.int32),
            clearance=jnp.zeros((max_steps,), dtype),
        )

        def cond(carry):
            step, done, *_ = carry
            return (step < max_steps) & ~done

        def body(carry):
            step, _, stop, state, plant, buffers = carry
            state = state._replace(qpos0=plant.qpos, qvel0=plant.qvel)
            start = state.iteration
            state, diagnostics = planner._optimize(state)
            ran = state.iteration - start
            choice = planner._choose(state)
            infeasible = ~choice.feasible
            u0 = choice.controls[0]
            stepped = mjx.step(model, plant.replace(ctrl=ctrl_fixed.at[decision].set(u0)))
            plant = jax.tree.map(lambda new, old: jnp.where(infeasible, old, new), stepped, plant)
            rows = jnp.arange(diagnostics.acceptance.shape[0]) < ran
            kinematic = mjx.kinematics(model, plant)
            values = dict(
                qpos=plant.qpos, qvel=plant.qvel, controls=u0, body_pos=kinematic.xpos[task.body_id],
                plan_cost=choice.cost, plan_feasible=choice.feasible, plan_body_pos=choice.body_pos,
                acceptance=jnp.sum(jnp.where(rows, diagnostics.acceptance, 0.0)) / jnp.maximum(ran, 1),
                iterations=ran.astype(jnp.int32), clearance=clearance_of(plant),
            )
            buffers = {k: buffers[k].at[step].set(values[k]) for k in buffers}
            reached = jnp.linalg.norm(plant.qpos[coords] - target) <= config.goal_tolerance
            non_finite = ~jnp.isfinite(plant.qpos).all()
            # stop codes: 0 running/step limit, 1 goal, 2 no feasible plan, 3 non-finite plant
            stop = jnp.where(infeasible, 2, jnp.where(non_finite, 3, jnp.where(reached, 1, 0)))
            done = stop > 0
            return step + jnp.where(infeasible, 0, 1), done, stop, warm_start(planner, state), plant, buffers

        init = (jnp.asarray(0), jnp.asarray(False), jnp.asarray(0), state, plant, buffers)
        steps, _, stop, _, _, buffers = jax.lax.while_loop(cond, body, init)
        return steps, stop, buffers

    state = planner.initial_state(seed=seed)
    plant = mjx.make_data(model).replace(qpos=jnp.asarray(task.qpos0, dtype), qvel=jnp.asarray(task.qvel0, dtype))
    t0 = time.perf_counter()
    # The compiled episode is kept on the planner: another episode of the same planner and
    # episode settings (seeds, repeats) reuses it instead of compiling again (12-14 s on the
    # H100, more on a CPU). Only the seed changes between such episodes, and it is an input.
    cache = planner.__dict__.setdefault("_compiled_mpc_episodes", {})
    key = (max_steps, float(config.goal_tolerance), tuple(int(c) for c in np.asarray(coords)))
    if key not in cache:
        cache[key] = jax.jit(episode).lower(state, plant).compile()
    lowered = cache[key]
    compile_time = time.perf_counter() - t0
    t0 = time.perf_counter()
    steps, stop, buffers = lowered(state, plant)
    jax.block_until_ready(buffers)
    wall_time = time.perf_counter() - t0
    steps, stop = int(steps), int(stop)
    b = {k: np.asarray(v)[:steps] for k, v in buffers.items()}
    start_pos = np.asarray(mjx.kinematics(model, plant).xpos[task.body_id])
    reason = {
        0: f"step limit ({max_steps}) reached",
        1: f"goal reached within {config.goal_tolerance} at MPC step {steps - 1}",
        2: f"no feasible plan at MPC step {steps}: stopped instead of applying an infeasible control",
        3: f"the plant state became non-finite at MPC step {steps - 1}",
    }[stop]
    margin = spec.margin if spec is not None else 0.0
    return _result(
        task,
        [task.qpos0, *b["qpos"]],
        [task.qvel0, *b["qvel"]],
        b["controls"],
        [start_pos, *b["body_pos"]],
        b["plan_cost"],
        b["plan_feasible"],
        b["plan_body_pos"],
        b["acceptance"],
        b["iterations"],
        b["clearance"],
        margin,
        stop == 1,
        reason,
        np.full(steps, wall_time / max(steps, 1)),
        wall_time,
        compile_time,
    )
