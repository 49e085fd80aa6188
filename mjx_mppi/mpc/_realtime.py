"""Real-time control: a planner that runs beside the plant, and episodes in wall-clock time.

``AsyncPlanner`` runs ``Planner.replan`` continuously in a thread of its own. A plant loop, at
its own rate and on its own clock, ``post``s each state it measures and reads ``action(t)``,
the control at time t from the newest plan (``mjx_mppi.core.Plan``: numpy, no device call, no
lock, so the plant never waits for the planner). Each replan:

1. takes the newest posted state ``(qpos, qvel)`` measured at ``t_s``;
2. with delay compensation (default), predicts the state at the time the new plan will take
   effect, ``t_e = t_s + n h``: the first physics step (h the MJCF timestep) at or after the
   plan's expected publication, the replan's start plus the mean duration of the recent
   replans; C MuJoCo steps the posted state on under the controls the plant is applying
   meanwhile, the current plan's; without
   it, plans from the posted state with ``t_e = t_s`` (the plant then skips the part of the
   plan that is already past when it arrives);
3. warm-starts the previous solution by the time elapsed since its start, ``(t_e - t_prev) /
   dt`` control steps (``ControlMap.shift_by``), and runs the K-loop (or as many updates as
   ``SamplingConfig.deadline_ms`` fits, ``IterationBudget``) from the predicted state;
4. publishes the plan with start ``t_e``. Until ``t_e`` the plant keeps reading the plan
   before it, so a plan that arrives early changes nothing before its time.

Its delay is measured per replan: from the state's time ``t_s`` to the plan's publication
(``RealtimeStats``). ``MpcConfig(realtime=True)`` (``mjx-mppi mpc TASK --realtime``) runs an
episode with it on the C MuJoCo plant, paced to the wall clock: the plant takes one MJCF
timestep per ``h`` seconds of wall time, reads the plan at every physics step, and counts a
step as late when the loop reached it over one timestep behind. Ctrl-C and an error in
either thread stop both; the planner thread is joined before ``run`` returns or raises.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import jax
import mujoco
import numpy as np

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core._plan import Plan
from mjx_mppi.core._planner import Planner
from mjx_mppi.core._types import OK
from mjx_mppi.mpc import _episode as episodes
from mjx_mppi.mpc._config import MpcConfig
from mjx_mppi.mpc._episode import (
    GOAL_REACHED,
    NO_FEASIBLE_PLAN,
    PLANT_DIVERGED,
    STEP_LIMIT,
    MpcResult,
)
from mjx_mppi.tasks import _model_check as model_check
from mjx_mppi.tasks._collision import host_clearance

# Replans whose durations the latency estimate averages.
_LATENCY_WINDOW = 8


@dataclasses.dataclass(frozen=True)
class Replan:
    """One replan of an ``AsyncPlanner`` (times in seconds on the plant's clock).

    state_time: when the state it planned from was measured (t_s); start: when its first
    control takes effect (t_e); began, published: when the replan started and when its plan was
    published; predicted_steps: the physics steps the state was predicted over (0 without delay
    compensation); shift: the control steps the previous solution was shifted by; result: its
    ``PlanResult`` (diagnostics, the plan applied); fell_back: the plan is the best feasible
    candidate in the infeasible mean's place; plan: the published ``Plan``.
    """

    state_time: float
    start: float
    began: float
    published: float
    predicted_steps: int
    shift: float
    result: Any
    fell_back: bool
    plan: Plan

    @property
    def delay(self) -> float:
        """From the state's measurement to the plan that used it being published."""
        return self.published - self.state_time

    @property
    def duration(self) -> float:
        """The replan's wall time: prediction, the K-loop and the transfer of its result."""
        return self.published - self.began


@dataclasses.dataclass(frozen=True)
class RealtimeStats:
    """What a real-time episode measured: its replans and how late the plant loop ran.

    replans: every published ``Replan``; duration: the episode's wall time (s); lateness (S*P,):
    per physics step, how far behind its time the plant loop reached it (s); timestep: h;
    compensate_delay; step_wall_times (S,): the wall-clock time (s from the plant's start) at
    the end of each MPC step.
    """

    replans: tuple
    duration: float
    lateness: np.ndarray
    timestep: float
    compensate_delay: bool
    step_wall_times: np.ndarray

    def metrics(self) -> dict[str, Any]:
        """Plain numbers for the JSON summary (milliseconds where it says ``_ms``)."""
        delay = np.array([r.delay for r in self.replans]) * 1e3
        planning = np.array([r.duration for r in self.replans]) * 1e3
        start_lag = np.array([r.published - r.start for r in self.replans]) * 1e3
        iterations = np.array([r.result.iterations for r in self.replans])

        def stat(values, fn):
            return float(fn(values)) if values.size else None

        late = self.lateness > self.timestep
        return {
            "compensate_delay": self.compensate_delay,
            "replans": len(self.replans),
            "replan_rate_hz": len(self.replans) / self.duration if self.duration > 0 else None,
            "delay_ms_mean": stat(delay, np.mean),
            "delay_ms_p95": stat(delay, lambda v: np.percentile(v, 95)),
            "delay_ms_max": stat(delay, np.max),
            "planning_ms_mean": stat(planning, np.mean),
            "planning_ms_p95": stat(planning, lambda v: np.percentile(v, 95)),
            "start_lag_ms_mean": stat(start_lag, np.mean),
            "iterations_per_replan_mean": stat(iterations, np.mean),
            "plant_steps": int(self.lateness.size),
            "plant_late_steps": int(np.sum(late)),
            "plant_lateness_ms_max": stat(self.lateness * 1e3, np.max),
            "fallback_replans": int(sum(r.fell_back for r in self.replans)),
        }


class AsyncPlanner:
    """``planner`` replanning continuously in a thread on the newest state a plant posts.

    ``AsyncPlanner(planner, seed=..., params=..., initial_mean=...)`` makes the planner state
    and compiles the replan (``compile_time``). ``start(qpos, qvel, t, clock)`` computes the
    first plan from that state (its start is ``t``), then starts the thread; ``clock()`` is the
    plant's clock in seconds (default ``time.perf_counter``). The plant loop calls
    ``post(qpos, qvel, t)`` with each measured state and ``action(t)`` for the control;
    ``stop()`` ends the thread (and re-raises an error it met). A context manager stops it on
    exit. ``on_infeasible`` is ``MpcConfig.on_infeasible``'s: where a replan's plan is
    infeasible, publish the best feasible candidate (``"best_feasible"``), publish nothing and
    report the failure (``"stop"``), or publish the plan anyway (``"mean"``); with no feasible
    candidate ``failure`` says what rejected what. ``predict_model``: the model the state is
    predicted with (default the task's).
    """

    def __init__(
        self,
        planner: Planner,
        *,
        seed: int | None = None,
        params=None,
        initial_mean=None,
        compensate_delay: bool = True,
        on_infeasible: str = "best_feasible",
        predict_model: mujoco.MjModel | None = None,
    ):
        if not isinstance(planner, Planner):
            raise HyperparameterError(
                f"AsyncPlanner needs a Planner (Planner(task, settings)), got "
                f"{type(planner).__name__}"
            )
        MpcConfig(on_infeasible=on_infeasible)  # validates the value
        self.planner, self.task = planner, planner.task
        self.compensate_delay, self.on_infeasible = bool(compensate_delay), on_infeasible
        t0 = time.perf_counter()
        self._state = planner.init(initial_mean, seed=seed, params=params)
        self.params = {k: np.asarray(v) for k, v in jax.device_get(self._state.params).items()}
        self._model = self.task.mj_model if predict_model is None else predict_model
        self._data = episodes.plant_data(self._model, self.task, self.params)
        self.timestep = float(self._model.opt.timestep)
        self.period = planner.control_period_s
        self._budget = planner.iteration_budget()
        # Compile the replan (the same program for every shift and, with a deadline, every
        # iteration count) with host arrays as the thread will pass them.
        jax.block_until_ready(self._call(self._state, self.task.qpos0, self.task.qvel0, 0.0))
        self.compile_time = time.perf_counter() - t0
        self._lock = threading.Lock()
        self._posted: tuple | None = None
        self._fresh = threading.Event()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._replans: tuple[Replan | None, Replan | None] = (None, None)  # previous, newest
        self.error: BaseException | None = None
        self.failure: str | None = None
        self.replans: list[Replan] = []
        self.updates = [0, 0]  # applied, run
        self.clock: Callable[[], float] = time.perf_counter

    # -- the plant's side ------------------------------------------------------------------

    def start(self, qpos, qvel, t: float = 0.0, clock: Callable[[], float] | None = None):
        """The first plan, from ``(qpos, qvel)`` at time ``t`` (synchronously: the plant needs a
        plan before its first step), then the replanning thread. Returns the first ``Replan``,
        or None when no plan can be published (``failure`` says why; no thread is started)."""
        if self._thread is not None:
            raise RuntimeError("this AsyncPlanner was started already")
        self.clock = clock or time.perf_counter
        first = self._replan((np.array(qpos), np.array(qvel), float(t)), predict=False)
        if first is None:
            return None
        self._thread = threading.Thread(target=self._run, name="mjx-mppi planner", daemon=True)
        self._thread.start()
        return first

    def post(self, qpos, qvel, t: float) -> None:
        """The plant's newest measured state, at time ``t`` on the clock; the next replan
        plans from it."""
        with self._lock:
            self._posted = (np.array(qpos, np.float64), np.array(qvel, np.float64), float(t))
        self._fresh.set()

    def action(self, t: float, *, smooth: bool = False) -> np.ndarray:
        """The decision control (nu,) at time ``t``: the newest plan's, or the one before it
        while ``t`` is before the newest's start (``Plan.action``)."""
        return self.in_effect(t).plan.action(t, smooth=smooth)

    def ctrl(self, t: float, *, smooth: bool = False) -> np.ndarray:
        """The full ``ctrl`` vector (the model's nu,) at time ``t``: ``action(t)`` with the fixed
        actuators at the task's ``ctrl_fixed``, numpy (``data.ctrl[:] = controller.ctrl(t)``)."""
        return self.task.host_ctrl(self.action(t, smooth=smooth))

    def in_effect(self, t: float) -> Replan:
        """The replan whose plan ``action(t)`` reads."""
        previous, newest = self._replans  # one read: the thread replaces the pair at once
        if newest is None:
            raise RuntimeError("no plan yet: call start(qpos, qvel, t) first")
        return previous if previous is not None and t < newest.start else newest

    @property
    def plan(self) -> Plan | None:
        """The newest published plan."""
        newest = self._replans[1]
        return None if newest is None else newest.plan

    @property
    def running(self) -> bool:
        """The thread is replanning (no error, no failure, not stopped)."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout: float | None = 30.0) -> None:
        """Stop replanning and join the thread (a replan under way finishes first); re-raise
        the error the thread met, if any."""
        self._halt.set()
        self._fresh.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if self.error is not None:
            error, self.error = self.error, None
            raise error

    def __enter__(self) -> AsyncPlanner:
        return self

    def __exit__(self, *exc_info) -> None:
        # On an exception already under way the thread's own error must not replace it.
        if exc_info[0] is None:
            self.stop()
        else:
            self.error = None if self.error is exc_info[1] else self.error
            self._halt.set()
            self._fresh.set()
            if self._thread is not None:
                self._thread.join(30.0)

    # -- the planner's side ----------------------------------------------------------------

    def _call(self, state, qpos, qvel, shift):
        """One replan of the planner (with the deadline's iteration count when set)."""
        dtype = np.dtype(state.qpos0.dtype)
        args = (state, np.asarray(qpos, dtype), np.asarray(qvel, dtype), shift)
        limit = () if self._budget is None else (self._budget.next(),)
        return self.planner.replan(*args, *limit)

    def _run(self) -> None:
        """Replan until stopped, on the newest posted state each time."""
        try:
            while not self._halt.is_set():
                self._fresh.wait(0.1)
                if self._halt.is_set():
                    return
                with self._lock:
                    posted, self._posted = self._posted, None
                    self._fresh.clear()
                if posted is not None and self._replan(posted, self.compensate_delay) is None:
                    return  # no feasible candidate: failure says why
        except BaseException as exc:  # noqa: BLE001 - handed to the plant's thread
            self.error = exc

    def _latency(self) -> float:
        """The expected duration of the next replan: the mean of the recent ones."""
        recent = self.replans[-_LATENCY_WINDOW:]
        return float(np.mean([r.duration for r in recent])) if recent else 0.0

    def _predict(self, qpos, qvel, t_s: float, steps: int):
        """The state ``steps`` physics steps after ``(qpos, qvel)`` at ``t_s`` under the controls
        the plant applies meanwhile (the current plan's, read at every physics step)."""
        data, task = self._data, self.task
        data.qpos[:], data.qvel[:], data.time = qpos, qvel, t_s
        # (C MuJoCo's warning callback is process-wide: run_realtime_episode's plant loop
        # collects the thread's warnings with its own.)
        for i in range(steps):
            data.ctrl[:] = task.host_ctrl(self.action(t_s + i * self.timestep))
            mujoco.mj_step(self._model, data)
        if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
            return qpos, qvel  # a prediction C MuJoCo cannot make: plan from the measurement
        return data.qpos.copy(), data.qvel.copy()

    def _replan(self, posted, predict: bool) -> Replan | None:
        """Plan from ``posted`` (qpos, qvel, t_s) and publish; None when nothing can be published
        (``failure`` says why)."""
        qpos, qvel, t_s = posted
        began = self.clock()
        steps = 0
        if predict:
            steps = max(0, math.ceil((began + self._latency() - t_s) / self.timestep - 1e-9))
            qpos, qvel = self._predict(qpos, qvel, t_s, steps)
        start = t_s + steps * self.timestep
        previous = self._replans[1]
        shift = 0.0 if previous is None else max(0.0, (start - previous.start) / self.period)
        t = time.perf_counter()
        _, solved, info = self._call(self._state, qpos, qvel, shift)
        result = self.planner.result(info, solved)  # blocks until the device is done
        if self._budget is not None:
            self._budget.record(result.iterations, time.perf_counter() - t)
        self.updates[0] += int(np.sum(result.diagnostics.status == OK))
        self.updates[1] += result.iterations
        result, fell_back, self.failure = episodes.applied_plan(
            result, self.on_infeasible, self.planner.sampling.num_samples
        )
        if self.failure is not None:
            return None
        self._state = solved
        replan = Replan(
            state_time=t_s,
            start=start,
            began=began,
            published=self.clock(),
            predicted_steps=steps,
            shift=shift,
            result=result,
            fell_back=fell_back,
            plan=self.planner.make_plan(result.controls, start),
        )
        self._replans = (previous, replan)
        self.replans.append(replan)
        return replan


def run_realtime_episode(
    planner: Planner,
    config: MpcConfig,
    *,
    seed: int | None = None,
    params=None,
    on_step=None,
    plant_model: mujoco.MjModel | None = None,
) -> MpcResult:
    """One episode on the C MuJoCo plant in wall-clock time, an ``AsyncPlanner`` beside it
    (``run_mpc`` with ``MpcConfig(realtime=True)``). A row of the result is one control
    period; its plan fields are those of the plan in effect at the period's start, its
    ``step_time`` that plan's replan duration. ``on_step`` is called in the plant loop after
    each control period (keep it short: its time is the plant's)."""
    return _RealtimeEpisode(planner, config, seed, params, on_step, plant_model).run()


class _RealtimeEpisode:
    """The plant loop of ``run_realtime_episode``."""

    def __init__(self, planner, config, seed, params, on_step, plant_model):
        self.planner, self.config, self.on_step = planner, config, on_step
        self.task = task = planner.task
        self.model = task.mj_model if plant_model is None else plant_model
        self.goal = episodes.make_goal(task, config)
        self.controller = AsyncPlanner(
            planner,
            seed=seed,
            params=params,
            initial_mean=episodes.first_mean(task, config),
            compensate_delay=config.compensate_delay,
            on_infeasible=config.on_infeasible,
        )
        self.params = self.controller.params
        self.data = episodes.plant_data(self.model, task, self.params)
        self.rows = episodes.start_rows(task, self.data)
        self.wall_times: list[float] = []
        self.hold = 0

    def run(self) -> MpcResult:
        """Pace the plant to the wall clock until a stop (Ctrl-C ends it cleanly)."""
        task, config, controller = self.task, self.config, self.controller
        h, period = float(self.model.opt.timestep), task.control_period
        lateness: list[float] = []
        code, step, reason, detail = STEP_LIMIT, 0, None, ""
        t0 = time.perf_counter()
        clock = lambda: time.perf_counter() - t0  # noqa: E731 - the plant's clock
        try:
            with model_check.quiet_mujoco_warnings():
                if controller.start(self.data.qpos, self.data.qvel, 0.0, clock) is None:
                    code, detail = NO_FEASIBLE_PLAN, controller.failure
                t0 = time.perf_counter()  # the plant starts once its first plan exists
                for step in range(config.max_steps if code == STEP_LIMIT else 0):
                    code, detail = self._control_period(step, h, period, clock, lateness)
                    if code != STEP_LIMIT:
                        break
        except KeyboardInterrupt:
            reason = f"interrupted after {len(self.rows['controls'])} MPC steps"
        finally:
            duration = clock()
            try:
                controller.stop()
            except KeyboardInterrupt:
                reason = reason or f"interrupted after {len(self.rows['controls'])} MPC steps"
        stats = RealtimeStats(
            replans=tuple(controller.replans[1:]),  # the first plan was made before the clock
            duration=duration,
            lateness=np.asarray(lateness),
            timestep=h,
            compensate_delay=controller.compensate_delay,
            step_wall_times=np.asarray(self.wall_times),
        )
        return episodes.stopped_episode(
            task,
            config,
            self.rows,
            code,
            step,
            reason,
            detail,
            wall_time=duration,
            compile_time=controller.compile_time,
            params=self.params,
            updates=controller.updates,
            realtime=stats,
        )

    def _control_period(self, step, h, period, clock, lateness) -> tuple[int, str]:
        """The ``period`` physics steps of MPC step ``step``, each at its wall-clock time;
        (stop code, detail)."""
        controller, data, task = self.controller, self.data, self.task
        first = None
        for i in range(period):
            t = (step * period + i) * h
            wait = t - clock()
            if wait > 0:
                time.sleep(wait)
            lateness.append(max(0.0, clock() - t))
            if controller.error is not None:
                controller.stop()  # re-raises the planner thread's error here
            if controller.failure is not None:
                return NO_FEASIBLE_PLAN, controller.failure
            controller.post(data.qpos, data.qvel, t)
            replan = controller.in_effect(t)
            control = replan.plan.action(t)
            if first is None:
                first = (control, replan)
            data.ctrl[:] = task.host_ctrl(control)
            divergence = model_check.step_or_divergence(self.model, data)
            if divergence:
                return PLANT_DIVERGED, divergence
        mujoco.mj_forward(self.model, data)
        control, replan = first
        result = replan.result
        row = dict(
            qpos=data.qpos.copy(),
            qvel=data.qvel.copy(),
            controls=control,
            body_pos=data.xpos[task.body_id].copy(),
            **episodes.plan_columns(result, replan.fell_back, self.planner.sampling.num_samples),
            clearance=host_clearance(self.model, data, task.obstacles),
            at_goal=float(self.goal(data, self.params)) <= self.config.goal_tolerance,
            step_time=replan.duration,
        )
        episodes.append_row(self.rows, row)
        self.wall_times.append(clock())
        if self.on_step is not None:
            self.on_step(step, result, self._info(row, replan))
        self.hold = int(episodes.advance_hold(self.hold, row["at_goal"]))
        if self.hold >= self.config.hold_steps and self.config.stop_at_goal:
            return GOAL_REACHED, ""
        return STEP_LIMIT, ""

    def _info(self, row: dict, replan: Replan) -> dict:
        """``on_step``'s info, as ``run_mpc``'s, with the wall-clock time of the step."""
        return {
            "body_pos": np.array(self.rows["body_pos"]),
            "qpos": row["qpos"],
            "plan_cost": row["plan_cost"],
            "acceptance": row["acceptance"],
            "solve_time": row["step_time"],
            "clearance": row["clearance"],
            "fallback": float(replan.fell_back),
            "applied": True,
            "wall_time": self.wall_times[-1],
        }
