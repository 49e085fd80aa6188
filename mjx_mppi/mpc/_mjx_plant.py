"""The MJX plant: a whole closed-loop episode as one compiled program.

The plant is MJX on the task's model with the planner's backend (``ExecutionConfig.backend``),
stepped with ``rollout.mjx_control_step`` (the rollouts' ``mjx_step``, the first control held for
``Task.control_period`` simulation steps); each MPC step is the planner's public ``Planner.step``
inside a ``while_loop`` over steps, so an episode makes no host round trip. The compiled episode is
owned by this module: ``_EPISODES`` maps a planner (weakly, so it dies with the planner) to
its compiled episodes by MPC config, and another episode of the same planner and config
(seeds, repeats, another ``initial_mean``) compiles nothing: the seed and the first mean are
inputs. A state that C MuJoCo would give up on (NaN, or a position, velocity or acceleration
above 1e10) ends the episode before that step, as on the C plant (``episode.MJX_DIVERGENCE``).
"""

from __future__ import annotations

import dataclasses
import time
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi.core._planner import Planner
from mjx_mppi.core._types import OK
from mjx_mppi.mpc._config import MpcConfig
from mjx_mppi.mpc._episode import (
    GOAL_REACHED,
    MJX_DIVERGENCE,
    NO_FEASIBLE_PLAN,
    PLANT_DIVERGED,
    STEP_LIMIT,
    MpcResult,
    advance_hold,
    episode_result,
    fallback,
    first_mean,
    infeasible_detail,
    make_goal,
    outcome,
    stops,
)
from mjx_mppi.sim._rollout import VIOLATION_NAMES, make_geometry, mjx_control_step, with_params
from mjx_mppi.tasks import _backend as backends

_EPISODES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
MAX_VALUE = 1e10  # C MuJoCo's mjMAXVAL: a larger |qpos|, |qvel| or |qacc| is a diverged simulation


def divergence(data) -> jax.Array:
    """Which of C MuJoCo's state tests the stepped ``data`` fails first (``episode.MJX_DIVERGENCE``;
    NaN or a magnitude above ``MAX_VALUE``), else 0; int32 (). In C MuJoCo's order: the
    acceleration (3) of the state stepped from, which ``mjx.step`` leaves in ``qacc``, then the new
    state's position (1) and velocity (2), which C MuJoCo tests at the start of the next step.
    Applied after every simulation step of a control period, as C MuJoCo tests every one."""
    bad = [
        ~(jnp.abs(x) <= MAX_VALUE).all() for x in (data.qacc, data.qpos, data.qvel)
    ]  # NaN compares False
    return jnp.where(bad[0], 3, jnp.where(bad[1], 1, jnp.where(bad[2], 2, 0))).astype(jnp.int32)


def _buffers(planner: Planner, max_steps: int) -> dict:
    """Zeroed per-step outputs of an episode, (max_steps, ...) each."""
    task, dtype = planner.task, jnp.result_type(float)
    nq, nv, T = task.mj_model.nq, task.mj_model.nv, task.horizon
    return dict(
        qpos=jnp.zeros((max_steps, nq), dtype),
        qvel=jnp.zeros((max_steps, nv), dtype),
        controls=jnp.zeros((max_steps, task.nu), dtype),
        body_pos=jnp.zeros((max_steps, 3), dtype),
        plan_cost=jnp.zeros((max_steps,), dtype),
        plan_feasible=jnp.zeros((max_steps,), bool),
        mean_cost=jnp.zeros((max_steps,), dtype),
        best_sample_cost=jnp.zeros((max_steps,), dtype),
        plan_from_mean=jnp.zeros((max_steps,), bool),
        plan_fallback=jnp.zeros((max_steps,), bool),
        at_goal=jnp.zeros((max_steps,), bool),
        mean_violation=jnp.zeros((max_steps,), jnp.int32),
        has_candidate=jnp.zeros((max_steps,), bool),
        plan_body_pos=jnp.zeros((max_steps, T + 1, 3), dtype),
        acceptance=jnp.zeros((max_steps,), dtype),
        infeasible=jnp.zeros((max_steps, len(VIOLATION_NAMES)), dtype),
        iterations=jnp.zeros((max_steps,), jnp.int32),
        clearance=jnp.zeros((max_steps,), dtype),
    )


def _plant_model(planner: Planner):
    """The plant's MJX model: the task's MJCF as written (not the planning model's solver
    options, ``Task.planning_options``), for the planner's backend."""
    return planner.task.mjx_model_for(
        planner.execution.backend, planner.execution.graph_mode, plant=True
    )


def make_episode(planner: Planner, config: MpcConfig):
    """``episode(state, plant) -> (steps run, stop code, divergence code, buffers, (updates applied,
    run), start body
    position (3,))``, traceable: MPC steps in a ``while_loop`` until the goal, the step limit, no
    feasible plan or
    a diverged plant (``divergence``; the diverged step is not applied)."""
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    task = planner.task
    model = _plant_model(planner)
    goal = make_goal(task, config)
    geometry = make_geometry(task)

    def body(carry):
        step, _, stop, _, state, plant, buffers, updates, hold = carry
        controls, next_state, info = planner.step(state, plant.qpos, plant.qvel)
        choice, ran = info.choice, info.iterations
        # The best feasible candidate where the plan is infeasible (on_infeasible), as the C
        # MuJoCo loop decides it.
        fell_back = fallback(choice.feasible, choice.best_cost, config.on_infeasible, jnp)
        infeasible = stops(choice.feasible, fell_back, config.on_infeasible, jnp)
        controls = jnp.where(fell_back, choice.best_controls, controls)
        stepped, applied, diverged = mjx_control_step(task, model, plant, controls[0], divergence)
        diverged = jnp.where(infeasible, 0, diverged)
        kept = infeasible | (diverged > 0)  # the state before: no step is applied
        plant = jax.tree.map(lambda new, old: jnp.where(kept, old, new), stepped, plant)
        rows = jnp.arange(info.diagnostics.acceptance.shape[0]) < ran
        updates = updates + jnp.stack(
            [jnp.sum(rows & (info.diagnostics.status == OK)), ran]
        ).astype(jnp.int32)
        per_row = jnp.maximum(ran, 1) * planner.sampling.num_samples
        kinematics = mjx.kinematics(model, plant)
        pos, clearance = geometry(kinematics)
        values = dict(
            qpos=plant.qpos,
            qvel=plant.qvel,
            controls=applied,
            body_pos=pos,
            plan_cost=jnp.where(fell_back, choice.best_cost, choice.cost),
            plan_feasible=choice.feasible | fell_back,
            plan_from_mean=choice.from_mean & ~fell_back,
            plan_fallback=fell_back,
            mean_cost=choice.mean_cost,
            best_sample_cost=jnp.min(jnp.where(rows, info.diagnostics.best_sample_cost, jnp.inf)),
            plan_body_pos=jnp.where(fell_back, choice.best_body_pos, choice.body_pos),
            mean_violation=choice.mean_violation,
            has_candidate=jnp.isfinite(choice.best_cost),
            acceptance=jnp.sum(jnp.where(rows, info.diagnostics.acceptance, 0.0))
            / jnp.maximum(ran, 1),
            infeasible=jnp.sum(
                jnp.where(rows[:, None], info.diagnostics.infeasible_samples, 0), axis=0
            )
            / per_row,
            iterations=ran.astype(jnp.int32),
            clearance=clearance,
        )
        reached = goal(kinematics, state.params) <= config.goal_tolerance
        values["at_goal"] = reached
        buffers = {k: buffers[k].at[step].set(values[k]) for k in buffers}
        hold = jnp.where(kept, hold, advance_hold(hold, reached, jnp))
        # The first time the hold is met (with stop_at_goal the episode ends there).
        held = hold >= config.hold_steps
        stop = jnp.where(
            infeasible,
            NO_FEASIBLE_PLAN,
            jnp.where(
                diverged > 0,
                PLANT_DIVERGED,
                jnp.where(held & config.stop_at_goal, GOAL_REACHED, STEP_LIMIT),
            ),
        )
        return (
            step + jnp.where(kept, 0, 1),
            stop != STEP_LIMIT,
            stop,
            diverged,
            next_state,
            plant,
            buffers,
            updates,
            hold,
        )

    def episode(state, plant):
        init = (
            jnp.asarray(0),
            jnp.asarray(False),
            jnp.asarray(STEP_LIMIT),
            jnp.asarray(0, jnp.int32),
            state,
            plant,
            _buffers(planner, config.max_steps),
            jnp.zeros(2, jnp.int32),
            jnp.asarray(0, jnp.int32),
        )
        steps, _, stop, diverged, _, _, buffers, updates, _ = jax.lax.while_loop(
            lambda c: (c[0] < config.max_steps) & ~c[1], body, init
        )
        start_pos = geometry(mjx.kinematics(model, plant))[
            0
        ]  # here, not eagerly on the host: ~230 small compilations
        return steps, stop, diverged, buffers, updates, start_pos

    return episode


def episode_inputs(planner: Planner, config: MpcConfig, *, seed=None, params=None):
    """(the planner's first state, the plant's start ``mjx.Data``) of an episode on the MJX
    plant: the arguments of its program (``make_episode``)."""
    task, model = planner.task, _plant_model(planner)
    state = planner.init(first_mean(task, config), seed=seed, params=params)
    plant = backends.make_data(task.mj_model, model, planner.execution.backend)
    plant = plant.replace(
        qpos=jnp.asarray(task.qpos0, plant.qpos.dtype),
        qvel=jnp.asarray(task.qvel0, plant.qvel.dtype),
    )
    plant = with_params(task, plant, jax.device_get(state.params))
    # The plant is placed as the planner's state is (replicated over the devices the samples
    # are split across, under shard_samples; else on the default device): one program cannot
    # take arguments committed to different devices, and the episode runs the planner's own
    # sharded step, so the samples stay split inside it.
    return state, jax.device_put(plant, state.qpos0.sharding)


def episode_key(config: MpcConfig) -> MpcConfig:
    """What an episode's program depends on of ``config``: all but the first mean (an input)."""
    return dataclasses.replace(config, initial_mean=None)


def put_episode_program(planner: Planner, config: MpcConfig, program) -> None:
    """Use ``program`` (a callable ``(state, plant) -> outputs`` of ``make_episode(planner,
    config)``'s, compiled) for ``planner``'s episodes under ``config``: how the command line
    puts a stored program in place (``cli._programs``)."""
    _EPISODES.setdefault(planner, {})[episode_key(config)] = program


def run_mjx_episode(
    planner: Planner, config: MpcConfig, *, seed: int | None = None, params=None
) -> MpcResult:
    """One episode on the MJX plant (``run_mpc(..., MpcConfig(plant="mjx"))``)."""
    task = planner.task
    state, plant = episode_inputs(planner, config, seed=seed, params=params)
    t0 = time.perf_counter()
    compiled = _EPISODES.setdefault(planner, {})
    key = episode_key(config)
    if key not in compiled:
        compiled[key] = jax.jit(make_episode(planner, config)).lower(state, plant).compile()
    compile_time = time.perf_counter() - t0
    t0 = time.perf_counter()
    steps, stop, diverged, buffers, updates, start_pos = compiled[key](state, plant)
    jax.block_until_ready(buffers)
    wall_time = time.perf_counter() - t0
    steps, stop, diverged = int(steps), int(stop), int(diverged)
    detail = MJX_DIVERGENCE.get(diverged, "")
    if stop == NO_FEASIBLE_PLAN:  # the stopped step's row, written but not counted
        row = {k: np.asarray(v)[steps] for k, v in buffers.items()}
        detail = infeasible_detail(
            row["mean_violation"], row["infeasible"], row["has_candidate"], config.on_infeasible
        )
    b = {k: np.asarray(v)[:steps] for k, v in buffers.items()}
    columns = dict(
        b,
        qpos=[task.qpos0, *b["qpos"]],
        qvel=[task.qvel0, *b["qvel"]],
        body_pos=[np.asarray(start_pos), *b["body_pos"]],
        step_time=np.full(steps, wall_time / max(steps, 1)),
    )
    # The stop code is set at the step that ended the episode: a goal after applying step
    # `steps - 1`; no feasible plan or a diverged plant instead of applying step `steps`.
    at = steps if stop in (NO_FEASIBLE_PLAN, PLANT_DIVERGED) else steps - 1
    success, reason = outcome(stop, at, config, b["at_goal"], detail, plant="MJX")
    return episode_result(
        task,
        columns,
        success=success,
        reason=reason,
        wall_time=wall_time,
        compile_time=compile_time,
        params=jax.device_get(state.params),
        updates=np.asarray(updates),
        diverged=stop == PLANT_DIVERGED,
        hold_steps=config.hold_steps,
        no_feasible_plan=stop == NO_FEASIBLE_PLAN,
    )
