"""Receding-horizon MPC: plan with K inner iterations, apply the first control, warm-start.

Each MPC step is one call of the planner's public ``Planner.step``: it plans from the plant's
current state, chooses the plan and warm-starts the next problem (the mean shifted one step,
the new last step repeating the old last); the loop applies the plan's first control to the
plant. The loop ends when the goal is reached within a tolerance, at a step limit, or when no
feasible plan exists (the plant is then left where it is rather than driven on).

The plant is C MuJoCo on the task's MJCF by default (the "real" system, stepped on the host,
``run_mpc``); ``plant="mjx"`` steps MJX instead, and the whole episode is then one compiled
program (``mjx_mppi.mpc._mjx_plant``). Your own loop needs only ``Planner.init`` and
``Planner.step`` (README: "Your own MPC loop").
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import mujoco
import numpy as np

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core import _sizes as sizes
from mjx_mppi.core._config import check_seed
from mjx_mppi.core._planner import Planner
from mjx_mppi.core._types import OK
from mjx_mppi.mpc._config import MpcConfig
from mjx_mppi.mpc._episode import (
    GOAL_REACHED,
    NO_FEASIBLE_PLAN,
    PLANT_DIVERGED,
    STEP_LIMIT,
    MpcResult,
    advance_hold,
    append_row,
    applied_plan,
    first_mean,
    make_goal,
    plan_columns,
    plant_data,
    start_rows,
    stopped_episode,
)
from mjx_mppi.mpc._mjx_plant import run_mjx_episode
from mjx_mppi.tasks import _model_check as model_check
from mjx_mppi.tasks._collision import host_clearance


def run_mpc(
    planner: Planner,
    config: MpcConfig | None = None,
    *,
    seed: int | None = None,
    params=None,
    on_step: Callable[[int, Any, dict], None] | None = None,
    plant_model: mujoco.MjModel | None = None,
) -> MpcResult:
    """Run one closed-loop episode of ``planner`` on its task's plant.

    ``params`` (name -> array) replaces some of the task's run-time parameters for the whole
    episode (a moved target or mocap body, another weight): nothing is recompiled for it.
    ``on_step(step, plan_result, info)`` is called on the host after each MPC step of the C
    MuJoCo plant (progress bars, recordings); ``info`` holds the executed path so far, the
    plant's ``qpos`` after the step and the step's metrics, ``info["fallback"]`` whether the
    step applied the best feasible candidate (``plan_result`` is then that plan), and
    ``info["applied"]``: False for the step that ended the episode without a feasible plan
    (nothing was applied; its diagnostics are in ``plan_result``), True otherwise. The MJX
    plant runs as one program and calls nothing. ``plant_model`` replaces the task's model as
    the C MuJoCo plant (a model variant the planner has not seen, e.g.
    ``randomize.variant_models``' with another seed: the robust planner's held-out test); its
    clearances are measured in its own geometry.
    """
    _check_arguments(planner, config, seed, on_step)
    config = config if config is not None else MpcConfig()
    sizes.check_episode(
        planner.task, planner.sampling, planner.execution, config.max_steps, config.plant
    )
    if plant_model is not None:
        _check_plant_model(planner.task, config, plant_model)
    if config.plant == "mjx":
        if planner.sampling.deadline_ms is not None:
            raise HyperparameterError(
                f"deadline_ms ({planner.sampling.deadline_ms:g}) needs a clock between MPC steps, "
                "and the MJX plant runs the whole episode as one compiled program; use plant = "
                '"mujoco" or drop deadline_ms'
            )
        return run_mjx_episode(planner, config, seed=seed, params=params)
    if config.realtime:
        from mjx_mppi.mpc._realtime import run_realtime_episode

        return run_realtime_episode(
            planner, config, seed=seed, params=params, on_step=on_step, plant_model=plant_model
        )
    return _CPlantEpisode(planner, config, seed, params, on_step, plant_model).run()


def _check_arguments(planner, config, seed, on_step) -> None:
    """``HyperparameterError`` naming the first argument of ``run_mpc`` of the wrong kind."""
    if not isinstance(planner, Planner):
        raise HyperparameterError(
            f"planner must be a Planner (Planner(task, settings)), got {type(planner).__name__}"
        )
    if config is not None and not isinstance(config, MpcConfig):
        raise HyperparameterError(
            "config must be an MpcConfig (e.g. MpcConfig(max_steps=200), or a task file's: "
            f"load_settings(path).mpc), got {config!r}"
        )
    if seed is not None:
        check_seed(seed)
    if on_step is not None and not callable(on_step):
        raise HyperparameterError(
            "on_step must be a function (step, plan_result, info) -> None, got "
            f"{type(on_step).__name__}"
        )


def _check_plant_model(task, config: MpcConfig, plant_model) -> None:
    """``HyperparameterError`` unless ``plant_model`` is a C MuJoCo model of the task's shape."""
    if not isinstance(plant_model, mujoco.MjModel) or config.plant == "mjx":
        raise HyperparameterError(
            f'plant_model must be a mujoco.MjModel for the C MuJoCo plant (plant = "mujoco"), '
            f"got {type(plant_model).__name__} with plant = {config.plant!r}"
        )
    dims = ("nq", "nv", "nu", "nbody", "ngeom", "nmocap")
    if any(getattr(plant_model, n) != getattr(task.mj_model, n) for n in dims):
        raise HyperparameterError(
            f"plant_model must have the task model's {', '.join(dims)} (a variant of it: "
            "randomize.variant_models), got a model of another shape"
        )


class _CPlantEpisode:
    """One C MuJoCo episode: the plant on the host, one ``Planner.step`` call per MPC step."""

    def __init__(
        self,
        planner: Planner,
        config: MpcConfig,
        seed: int | None,
        params,
        on_step,
        plant_model=None,
    ):
        """The plant at the task's start, the planner's state and its compiled step warmed up."""
        self.planner, self.config, self.on_step = planner, config, on_step
        self.task = task = planner.task
        self.model = task.mj_model if plant_model is None else plant_model
        self.goal = make_goal(task, config)
        t0 = time.perf_counter()
        self.state = planner.init(first_mean(task, config), seed=seed, params=params)
        # The plant's mocap bodies (moved targets, obstacles) follow the planner's parameters.
        self.params = {k: np.asarray(v) for k, v in jax.device_get(self.state.params).items()}
        self.data = plant_data(self.model, task, self.params)
        # Compile the step (K-loop, plan choice, warm start: one program) outside the timed
        # episode, with host arrays as in the loop (device arrays of another placement would
        # compile again there). A planner that ran an episode before compiles nothing here.
        # With a deadline (sampling.deadline_ms) each step runs budget.next() updates: an input
        # of the same compiled step, warmed up here with one.
        self.budget = planner.iteration_budget()
        limit = () if self.budget is None else (1,)
        jax.block_until_ready(
            planner.step(
                self.state, np.asarray(self.state.qpos0), np.asarray(self.state.qvel0), *limit
            )
        )
        self.compile_time = time.perf_counter() - t0
        self.rows = start_rows(task, self.data)
        self.callback_time = 0.0
        self.updates = [0, 0]  # applied, run: over every planning call
        self.divergence = ""  # how the plant diverged (model_check.DIVERGENCE), if it did
        self.infeasible: str | None = None  # what rejected the plan of the step that stopped it
        self.hold = 0  # consecutive steps at the goal

    def run(self) -> MpcResult:
        """Step until a stop code or the step limit (Ctrl-C ends it cleanly); the episode."""
        code, step, reason = STEP_LIMIT, 0, None
        start = time.perf_counter()
        try:
            with model_check.quiet_mujoco_warnings():
                for step in range(self.config.max_steps):
                    code = self._step(step)
                    if code != STEP_LIMIT:
                        break
        except KeyboardInterrupt:
            # Ctrl-C ends the episode cleanly: the steps done so far are returned (and recorded).
            reason = f"interrupted after {len(self.rows['controls'])} MPC steps"
        return stopped_episode(
            self.task,
            self.config,
            self.rows,
            code,
            step,
            reason,
            self.divergence or self.infeasible or "",
            wall_time=time.perf_counter() - start - self.callback_time,
            compile_time=self.compile_time,
            params=self.params,
            updates=self.updates,
            deadline_misses=None if self.budget is None else self.budget.misses,
        )

    def _step(self, step: int) -> int:
        """Plan, apply the first control, record; returns the stop code (STEP_LIMIT: go on)."""
        planner, task, data, model = self.planner, self.task, self.data, self.model
        step_start = time.perf_counter()
        dtype = np.dtype(self.state.qpos0.dtype)
        limit = () if self.budget is None else (self.budget.next(),)
        _, next_state, info = planner.step(
            self.state, data.qpos.astype(dtype), data.qvel.astype(dtype), *limit
        )
        if self.budget is not None:
            jax.block_until_ready(info)
            self.budget.record(int(info.iterations), time.perf_counter() - step_start)
        result = planner.result(info, next_state)
        self.updates[0] += int(np.sum(result.diagnostics.status == OK))
        self.updates[1] += result.iterations
        # The best feasible candidate in the mean's place where the mean is infeasible (with
        # on_infeasible = "best_feasible"), or nothing to apply.
        result, fell_back, self.infeasible = applied_plan(
            result, self.config.on_infeasible, planner.sampling.num_samples
        )
        if self.infeasible is not None:
            self._report(step, result, applied=False, fell_back=False, step_start=step_start)
            return NO_FEASIBLE_PLAN
        data.ctrl[:] = np.asarray(task.full_controls(result.controls[0]))
        # The control held for one control period; a state C MuJoCo gave up on (and reset) ends the
        # episode, the step left out of the executed path.
        self.divergence = (
            model_check.step_or_divergence(model, data, nstep=task.control_period) or ""
        )
        if self.divergence:
            return PLANT_DIVERGED
        mujoco.mj_forward(
            model, data
        )  # kinematics of the new state, for its position and clearance
        row = dict(
            qpos=data.qpos.copy(),
            qvel=data.qvel.copy(),
            controls=result.controls[0].copy(),
            body_pos=data.xpos[task.body_id].copy(),
            **plan_columns(result, fell_back, planner.sampling.num_samples),
            clearance=host_clearance(model, data, task.obstacles),
            at_goal=float(self.goal(data, self.params)) <= self.config.goal_tolerance,
            step_time=time.perf_counter() - step_start,
        )
        append_row(self.rows, row)
        self._report(step, result, applied=True, fell_back=fell_back, row=row)
        self.state = next_state
        self.hold = int(advance_hold(self.hold, row["at_goal"]))
        # The first time the hold is met (with stop_at_goal the episode ends there).
        if self.hold >= self.config.hold_steps and self.config.stop_at_goal:
            return GOAL_REACHED
        return STEP_LIMIT

    def _report(
        self, step: int, result, *, applied: bool, fell_back: bool, row=None, step_start=0.0
    ) -> None:
        """Call ``on_step`` with its ``info`` (``run_mpc``): the executed path so far, the plant's
        qpos and the step's metrics, from the step's ``row`` when it was applied. Built only
        when there is a callback; its time is the caller's, not the controller's."""
        if self.on_step is None:
            return
        callback_start = time.perf_counter()
        clearance = self.rows["clearance"]
        info = {
            "body_pos": np.array(self.rows["body_pos"]),
            "qpos": self.data.qpos.copy(),
            "plan_cost": result.cost,
            "acceptance": float(np.mean(result.diagnostics.acceptance)),
            "solve_time": row["step_time"] if row else callback_start - step_start,
            "clearance": row["clearance"] if row else (clearance[-1] if clearance else np.inf),
            "fallback": float(fell_back),
            "applied": applied,
        }
        self.on_step(step, result, info)
        self.callback_time += time.perf_counter() - callback_start
