"""What a closed-loop episode returns and why it stopped, shared by both plants.

``MpcResult`` is one episode on the host; ``episode_result`` builds it from per-step columns
(the executed cost and the collision count computed once, here); ``stop_reason`` is the one
place the stop sentences are written; ``make_goal`` is the goal test of both plants.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.mpc._config import MpcConfig
from mjx_mppi.sim._rollout import VIOLATION_NAMES
from mjx_mppi.tasks import _terms as terms
from mjx_mppi.tasks._task import Task, Trajectory

# Why an episode stopped, written once for both plants (``stop_reason``).
STEP_LIMIT, GOAL_REACHED, NO_FEASIBLE_PLAN, PLANT_DIVERGED = 0, 1, 2, 3


# How the MJX plant diverged, by ``mjx_plant``'s divergence code: C MuJoCo's own tests of a state
# (mj_checkPos, mj_checkVel, mj_checkAcc: NaN or a magnitude above mjMAXVAL = 1e10), which MJX
# does not make. C MuJoCo resets such a state and warns; the MJX plant stops before it.
MJX_DIVERGENCE = {
    1: "a position became NaN or above 1e10 in magnitude (C MuJoCo's mjWARN_BADQPOS test)",
    2: "a velocity became NaN or above 1e10 in magnitude (C MuJoCo's mjWARN_BADQVEL test)",
    3: "the acceleration became NaN or above 1e10 in magnitude, the simulation is unstable (C "
    "MuJoCo's "
    "mjWARN_BADQACC test)",
}


def stop_reason(
    code: int, step: int, config: MpcConfig, detail: str = "", plant: str = "C MuJoCo"
) -> str:
    """The sentence for stop ``code`` at MPC step ``step`` (0-based); ``detail`` says how the
    ``plant`` ("C MuJoCo" or "MJX") diverged (``model_check.DIVERGENCE``, ``MJX_DIVERGENCE``),
    or which constraints rejected the plan (``infeasible_detail``)."""
    held = "" if config.hold_steps == 1 else f" and held for {config.hold_steps} steps"
    fix = (
        'apply the best feasible candidate instead with on_infeasible = "best_feasible", or '
        if config.on_infeasible == "stop"
        else ""
    )
    return {
        STEP_LIMIT: f"step limit ({config.max_steps}) reached",
        GOAL_REACHED: f"goal reached within {config.goal_tolerance}{held} at MPC step {step}",
        NO_FEASIBLE_PLAN: f"no feasible plan at MPC step {step}: {detail}; stopped instead of "
        f"applying an infeasible control ({fix}lower sigma, raise the sample count, or apply the "
        'mean anyway with on_infeasible = "mean")',
        PLANT_DIVERGED: f"the {plant} plant diverged at MPC step {step}: {detail}; the episode "
        "ends at the state "
        "before that step (lower the control range or sigma, or the MJCF timestep)",
    }[code]


def outcome(
    code: int, step: int, config: MpcConfig, at_goal, detail: str = "", plant: str = "C MuJoCo"
) -> tuple[bool, str]:
    """(success, reason) of an episode that stopped with ``code`` at ``step``: success is the
    goal held for ``hold_steps`` consecutive steps of the ``at_goal`` column (S,), in an episode
    that ended at the goal or at the step limit (not for want of a plan, nor diverged)."""
    held = held_from(at_goal, config.hold_steps) is not None
    reason = stop_reason(code, step, config, detail, plant)
    if code == STEP_LIMIT and held:
        reason += f"; the goal was held for {config.hold_steps} steps"
    return held and code in (GOAL_REACHED, STEP_LIMIT), reason


def infeasible_detail(
    mean_violation: int, fractions, has_candidate: bool, on_infeasible: str
) -> str:
    """What rejected the plan of a stopped step: the mean's violated constraints (its
    violation bits) and the samples' causes (per-cause fractions, ``VIOLATION_NAMES`` order,
    mean over the step's iterations)."""
    mean_causes = [name for bit, name in VIOLATION_NAMES.items() if int(mean_violation) & bit]
    causes = ", ".join(
        f"{name} {100 * f:.0f}%" for name, f in zip(VIOLATION_NAMES.values(), fractions) if f > 0
    )
    mean = f"the mean's plan violates: {', '.join(mean_causes) or 'none'}"
    if has_candidate and on_infeasible == "stop":
        return f'{mean} (on_infeasible = "stop"; samples rejected: {causes or "none"})'
    return f"{mean}, and no sample of the step was feasible (rejected: {causes or 'none'})"


def fallback(feasible, best_cost, on_infeasible: str, xp=np):
    """Whether a step applies the best feasible candidate (``on_infeasible="best_feasible"``, the
    plan infeasible, a feasible candidate found: ``best_cost`` finite). Traceable (xp=jnp)."""
    if on_infeasible != "best_feasible":
        return xp.zeros_like(feasible, dtype=bool)
    return ~feasible & xp.isfinite(best_cost)


def plant_data(model: mujoco.MjModel, task: Task, params) -> mujoco.MjData:
    """C MuJoCo data of the plant ``model`` at the task's start, its mocap bodies (moved targets,
    obstacles) where the run-time ``params`` put them, its kinematics computed."""
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
    if model.nmocap:
        data.mocap_pos[:], data.mocap_quat[:] = params["mocap_pos"], params["mocap_quat"]
    mujoco.mj_forward(model, data)
    return data


def start_rows(task: Task, data: mujoco.MjData) -> dict[str, list]:
    """An episode's columns (``STEP_COLUMNS``), the states holding the plant's start in ``data``."""
    rows: dict[str, list] = {k: [] for k in STEP_COLUMNS}
    for k, v in (("qpos", data.qpos), ("qvel", data.qvel), ("body_pos", data.xpos[task.body_id])):
        rows[k].append(v.copy())
    return rows


def append_row(rows: dict[str, list], row: dict) -> None:
    """Add one step's values (``STEP_COLUMNS``) to the episode's columns. Every column grows
    together, the controls last: an interrupt never leaves the episode ragged
    (``stopped_episode`` trims the state columns to the controls' length)."""
    for k in STEP_COLUMNS:
        if k != "controls":
            rows[k].append(row[k])
    rows["controls"].append(row["controls"])


def infeasible_fractions(result, num_samples: int) -> np.ndarray:
    """The fraction of samples infeasible for each cause (``VIOLATION_NAMES``), mean over the
    iterations of a step's host ``PlanResult``."""
    return np.mean(result.diagnostics.infeasible_samples, axis=0) / num_samples


def applied_plan(result, on_infeasible: str, num_samples: int) -> tuple[Any, bool, str | None]:
    """What a host-stepped MPC step applies from its ``PlanResult``: ``(result, fell_back,
    None)``, the result being the best feasible candidate's where the plan was infeasible and
    ``on_infeasible`` asks for the fallback; or ``(result, False, why)`` when nothing can be
    applied (``infeasible_detail``: the constraints that rejected the mean and the samples)."""
    feasible = np.bool_(result.feasible)
    fell_back = bool(fallback(feasible, result.best_cost, on_infeasible))
    if stops(feasible, fell_back, on_infeasible):
        why = infeasible_detail(
            result.mean_violation,
            infeasible_fractions(result, num_samples),
            np.isfinite(result.best_cost),
            on_infeasible,
        )
        return result, False, why
    return (with_fallback(result) if fell_back else result), fell_back, None


def with_fallback(result):
    """A step's host ``PlanResult`` with its best feasible candidate in the plan's place (the
    ``"best_feasible"`` fallback), labelled so."""
    return result._replace(
        controls=result.best_controls,
        cost=result.best_cost,
        feasible=True,
        source="best_feasible",
        body_pos=result.best_body_pos,
        qpos=result.best_qpos,
    )


def plan_columns(result, fell_back: bool, num_samples: int) -> dict:
    """The plan's columns of an episode row (``STEP_COLUMNS``) from the host ``PlanResult`` of
    the plan applied: its cost, feasibility and path, the step's acceptance, the per-cause
    fractions of infeasible samples (mean over its iterations) and its iteration count."""
    return dict(
        plan_cost=result.cost,
        plan_feasible=result.feasible,
        mean_cost=result.final_mean_cost,
        best_sample_cost=result.best_sample_cost,
        plan_from_mean=result.source == "mean",
        plan_fallback=fell_back,
        plan_body_pos=result.body_pos,
        acceptance=float(np.mean(result.diagnostics.acceptance)),
        infeasible=infeasible_fractions(result, num_samples),
        iterations=result.iterations,
    )


def stops(feasible, fell_back, on_infeasible: str, xp=np):
    """Whether a step ends the episode for want of a feasible plan (never under ``"mean"``)."""
    if on_infeasible == "mean":
        return xp.zeros_like(feasible, dtype=bool)
    return ~feasible & ~fell_back


class MpcResult(NamedTuple):
    """One closed-loop episode (S = MPC steps run), numpy on the host.

    qpos (S+1, nq), qvel (S+1, nv): the executed plant states; controls (S, nu): applied
    decision controls; body_pos (S+1, 3): executed path of the task's body; plan_cost (S,):
    cost of the chosen plan at each step; plan_feasible (S,); mean_cost (S,), best_sample_cost
    (S,): the final mean's cost and the best feasible sample's (inf if none) at each step,
    whichever was applied; plan_from_mean (S,): the plan
    applied was the family's mean (False: the best sample, under plan_choice="best" or as a
    fallback); plan_fallback (S,): the step applied the best feasible candidate because the plan
    was infeasible (``MpcConfig.on_infeasible``); plan_body_pos (S, T+1, 3): the path of the plan
    applied;
    acceptance (S,): mean sample acceptance over the step's iterations; infeasible (S, 4): the
    fraction of samples infeasible for each cause (``rollout.VIOLATION_NAMES``), mean over the
    step's iterations; iterations (S,);
    clearance (S,): robot-obstacle distance of each executed state 1..S (inf without
    obstacles); at_goal (S,): the goal test held after the step; collisions: executed states
    with clearance below the margin; success: goal reached (and held for hold_steps);
    reason: why the loop stopped; executed_cost: the task cost summed along the executed path;
    step_time (S,): wall time per step; updates_applied, updates_run: the K-loop updates
    applied (status ok) and run over every planning call of the episode, the
    last one (which may have found no feasible plan) included; diverged: the plant's state failed
    C MuJoCo's tests (``PLANT_DIVERGED``; ``model_check.DIVERGENCE``, ``MJX_DIVERGENCE``);
    goal_steps, first_goal_step, held_from: steps at the goal, the first, and the first step of
    the first run of ``MpcConfig.hold_steps`` consecutive ones (None: not reached, not held);
    no_feasible_plan: the episode stopped for want of a feasible plan (``on_infeasible``);
    deadline_misses: steps slower than ``SamplingConfig.deadline_ms`` (None without one);
    realtime: a real-time episode's ``RealtimeStats`` (``MpcConfig.realtime``; None otherwise);
    wall_time: the episode without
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
    mean_cost: np.ndarray
    best_sample_cost: np.ndarray
    plan_from_mean: np.ndarray
    plan_fallback: np.ndarray
    plan_body_pos: np.ndarray
    acceptance: np.ndarray
    infeasible: np.ndarray
    iterations: np.ndarray
    clearance: np.ndarray
    at_goal: np.ndarray
    collisions: int
    success: bool
    reason: str
    executed_cost: float
    step_time: np.ndarray
    wall_time: float
    compile_time: float
    updates_applied: int = 0
    updates_run: int = 0
    diverged: bool = False
    goal_steps: int = 0
    first_goal_step: int | None = None
    held_from: int | None = None
    no_feasible_plan: bool = False
    deadline_misses: int | None = None
    realtime: Any = None

    @property
    def steps(self) -> int:
        """S, the MPC steps run."""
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
            "infeasible_by_cause": infeasible_by_cause(self.infeasible),
            "average_plan_cost": float(np.mean(self.plan_cost)) if self.steps else math.nan,
            "average_mean_cost": _finite_mean(self.mean_cost),
            "average_best_sample_cost": _finite_mean(self.best_sample_cost),
            "best_sample_steps": int(np.sum(~self.plan_from_mean & ~self.plan_fallback)),
            "fallback_steps": int(np.sum(self.plan_fallback)),
            "infeasible_steps_applied": int(np.sum(~self.plan_feasible & ~self.plan_fallback)),
            "goal_steps": self.goal_steps,
            "first_goal_step": self.first_goal_step,
            "held_from": self.held_from,
            "executed_cost": self.executed_cost,
            "collisions": self.collisions,
            "min_clearance": float(np.min(self.clearance)) if self.steps else math.inf,
            "updates_applied": self.updates_applied,
            "updates_run": self.updates_run,
            "plant_diverged": self.diverged,
            "no_feasible_plan": self.no_feasible_plan,
            **_iteration_metrics(self.iterations),
            **({} if self.deadline_misses is None else {"deadline_misses": self.deadline_misses}),
            **({} if self.realtime is None else {"realtime_stats": self.realtime.metrics()}),
        }


def _iteration_metrics(iterations: np.ndarray) -> dict[str, Any]:
    """The inner iterations per MPC step: mean, least and most (a deadline varies them)."""
    if not len(iterations):
        return {"iterations_mean": math.nan, "iterations_min": None, "iterations_max": None}
    return {
        "iterations_mean": float(np.mean(iterations)),
        "iterations_min": int(np.min(iterations)),
        "iterations_max": int(np.max(iterations)),
    }


def infeasible_by_cause(fractions: np.ndarray) -> dict[str, float]:
    """``{cause: mean fraction of samples}`` over the rows of (rows, 4) per-cause fractions
    (``rollout.VIOLATION_NAMES`` order; zeros when there are no rows)."""
    mean = np.mean(fractions, axis=0) if len(fractions) else np.zeros(len(VIOLATION_NAMES))
    return {name: float(value) for name, value in zip(VIOLATION_NAMES.values(), mean)}


def _finite_mean(values: np.ndarray) -> float:
    """Mean of the finite entries of a (S,) column (NaN if none)."""
    finite = values[np.isfinite(values)]
    return float(np.mean(finite)) if finite.size else math.nan


# Per-step columns of an episode (the rows of MpcResult with a leading S or S+1).
STEP_COLUMNS = (
    "qpos",
    "qvel",
    "controls",
    "body_pos",
    "plan_cost",
    "plan_feasible",
    "mean_cost",
    "best_sample_cost",
    "plan_from_mean",
    "plan_fallback",
    "plan_body_pos",
    "acceptance",
    "infeasible",
    "iterations",
    "clearance",
    "at_goal",
    "step_time",
)


def executed_trajectory(task: Task, qpos, qvel, controls, body_pos, params) -> Trajectory:
    """The executed path (S+1 states, S controls) as a ``Trajectory`` for the task's cost; the
    traced sites, bodies and sensors (``Task.trace``) measured on the host with C MuJoCo's
    forward pass at each state (under the control applied there, the last one at the end)."""
    traced = {}
    if any(task.trace):
        model, data = task.mj_model, mujoco.MjData(task.mj_model)
        if model.nmocap:
            data.mocap_pos[:], data.mocap_quat[:] = params["mocap_pos"], params["mocap_quat"]
        rows = []
        for t in range(len(qpos)):
            data.qpos[:], data.qvel[:] = qpos[t], qvel[t]
            data.ctrl[:] = np.asarray(task.full_controls(controls[min(t, len(controls) - 1)]))
            mujoco.mj_forward(model, data)
            rows.append(
                {
                    k: {n: np.array(v) for n, v in d.items()}
                    for k, d in terms.observe(model, task.trace, data).items()
                }
            )
        traced = {
            k: {n: jnp.asarray(np.stack([r[k][n] for r in rows])) for n in rows[0][k]}
            for k in rows[0]
        }
    return Trajectory(
        jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(controls), jnp.asarray(body_pos), **traced
    )


def episode_result(
    task: Task,
    columns: dict[str, Any],
    *,
    success: bool,
    reason: str,
    wall_time: float,
    compile_time: float,
    params=None,
    updates=(0, 0),
    diverged=False,
    hold_steps: int = 1,
    no_feasible_plan: bool = False,
    deadline_misses: int | None = None,
    realtime: Any = None,
) -> MpcResult:
    """An ``MpcResult`` from its ``STEP_COLUMNS`` (states with the start first, S + 1 rows;
    the rest S rows) and ``updates`` (applied, run), with the executed cost (under ``params``,
    default the task's) and the collision count computed here, and the goal counts of the
    ``at_goal`` column under ``hold_steps`` (``goal_fields``)."""
    params = task.params if params is None else {k: np.asarray(v) for k, v in params.items()}
    c = {k: np.asarray(columns[k]) for k in STEP_COLUMNS}
    controls = c["controls"].reshape(-1, task.nu)
    clearance = c["clearance"].astype(np.float64)
    executed = 0.0
    if len(controls):
        executed = float(
            task.cost(
                executed_trajectory(task, c["qpos"], c["qvel"], controls, c["body_pos"], params),
                terms.cast_params(params, jnp.result_type(float)),
            )
        )
    margin = task.obstacles.margin if task.obstacles is not None else 0.0
    return MpcResult(
        qpos=c["qpos"],
        qvel=c["qvel"],
        controls=controls,
        body_pos=c["body_pos"],
        plan_cost=c["plan_cost"].astype(np.float64),
        plan_feasible=c["plan_feasible"].astype(bool),
        mean_cost=c["mean_cost"].astype(np.float64),
        best_sample_cost=c["best_sample_cost"].astype(np.float64),
        plan_from_mean=c["plan_from_mean"].astype(bool),
        plan_fallback=c["plan_fallback"].astype(bool),
        plan_body_pos=c["plan_body_pos"].reshape(-1, task.horizon + 1, 3),
        acceptance=c["acceptance"].astype(np.float64),
        infeasible=c["infeasible"].reshape(-1, len(VIOLATION_NAMES)).astype(np.float64),
        iterations=c["iterations"].astype(np.int64),
        clearance=clearance,
        collisions=int(np.sum(clearance < margin)),
        success=success,
        reason=reason,
        executed_cost=executed,
        step_time=c["step_time"].astype(np.float64),
        wall_time=wall_time,
        compile_time=compile_time,
        updates_applied=int(updates[0]),
        updates_run=int(updates[1]),
        diverged=bool(diverged),
        at_goal=c["at_goal"].astype(bool),
        **goal_fields(c["at_goal"], hold_steps),
        no_feasible_plan=bool(no_feasible_plan),
        deadline_misses=deadline_misses,
        realtime=realtime,
    )


def stopped_episode(
    task: Task,
    config: MpcConfig,
    rows: dict,
    code: int,
    step: int,
    interrupted: str | None,
    detail: str = "",
    **fields,
) -> MpcResult:
    """The ``MpcResult`` of a host-stepped episode that stopped with ``code`` at ``step`` (its
    ``detail``: how it diverged, what rejected the plan), from its ``rows`` (``STEP_COLUMNS``
    lists, the states one longer), trimmed to the controls' length; ``interrupted``: the reason
    of a Ctrl-C (no success then), else None. ``fields`` go to ``episode_result``."""
    steps_done = len(rows["controls"])
    columns = {k: v[: steps_done + (k in ("qpos", "qvel", "body_pos"))] for k, v in rows.items()}
    success, stopped = outcome(code, step, config, columns["at_goal"], detail)
    return episode_result(
        task,
        columns,
        success=success and interrupted is None,
        reason=interrupted or stopped,
        diverged=code == PLANT_DIVERGED,
        hold_steps=config.hold_steps,
        no_feasible_plan=code == NO_FEASIBLE_PLAN and interrupted is None,
        **fields,
    )


def goal_fields(at_goal, hold_steps: int) -> dict:
    """``goal_steps`` (how many), ``first_goal_step`` and ``held_from`` of a (S,) bool column of
    goal tests (None where there is none)."""
    inside = np.asarray(at_goal, bool).reshape(-1)
    hits = np.flatnonzero(inside)
    return dict(
        goal_steps=int(inside.sum()),
        first_goal_step=int(hits[0]) if hits.size else None,
        held_from=held_from(inside, hold_steps),
    )


def advance_hold(hold, inside, xp=np):
    """The count of consecutive steps at the goal after a step: one more where the goal test
    holds, else zero (a gap starts the count again). Both plants count with it (xp=jnp)."""
    return xp.where(inside, hold + 1, 0)


def held_from(goal, hold_steps: int) -> int | None:
    """The first step of the first run of ``hold_steps`` consecutive goal tests, else None."""
    run = 0
    for step, inside in enumerate(np.asarray(goal, bool)):
        run = int(advance_hold(run, inside))
        if run >= hold_steps:
            return step - hold_steps + 1
    return None


def goal_coordinates(task: Task, config: MpcConfig) -> np.ndarray:
    """The qpos indices of the goal test: the config's, else every qpos with a cost weight."""
    coords = (
        np.flatnonzero(task.qpos_weight > 0)
        if config.goal_coordinates is None
        else np.asarray(config.goal_coordinates)
    )
    if coords.size == 0 or coords.max() >= task.mj_model.nq:
        raise HyperparameterError(
            f"goal_coordinates {coords.tolist()} must be qpos indices below nq = "
            f"{task.mj_model.nq}; "
            "set [mpc] goal_coordinates (or goal = { site = ... }) or give the task a qpos cost "
            "weight"
        )
    return coords


def first_mean(task: Task, config: MpcConfig) -> np.ndarray:
    """The episode's first mean (T, nu): ``config.initial_mean`` ((nu,) held over the horizon, or
    (T, nu)), checked against the task's shape and, under ``controls = "reject"``, its control
    box (``HyperparameterError``); else the task's nominal ``ctrl0``."""
    if config.initial_mean is None:
        return task.ctrl0
    return validate.control_sequence(
        "MpcConfig.initial_mean",
        config.initial_mean,
        task.horizon,
        task.ctrl_lower,
        task.ctrl_upper,
        reject=task.control_bounds == "reject",
    )


def make_goal(task: Task, config: MpcConfig):
    """``distance(data, params)``: how far the plant state in ``data`` (an ``mjx.Data`` or
    ``mujoco.MjData`` after its kinematics) is from the goal, under the run-time ``params``
    (so a moved target moves the goal). The goal is reached when it is <= ``goal_tolerance``.
    Checked here, before any episode compiles (``HyperparameterError``)."""
    kind = (
        "site" if config.goal_site is not None else "body" if config.goal_body is not None else None
    )
    if kind is None:
        coords = goal_coordinates(task, config)
        return lambda data, params: _xp(data).linalg.norm(
            data.qpos[coords] - params["qpos_target"][coords]
        )
    name = config.goal_site if kind == "site" else config.goal_body
    term = next((t for t in task.terms if t.kind == kind and t.name == name), None)
    if term is None:
        raise HyperparameterError(
            f"goal_{kind} {name!r} has no cost term to take its target from; add a [[cost.{kind}]] "
            "with "
            f"name = {name!r} and a target to the task"
        )

    def distance(data, params):
        observed = terms.observe(task.mj_model, task.trace, data)
        return _xp(data).linalg.norm(
            terms.point_position(term, observed) - terms.point_target(term, observed, params)
        )

    return distance


def _xp(data):
    """numpy for C MuJoCo's data (the host plant's goal test in float64), else jax.numpy."""
    return np if isinstance(data, mujoco.MjData) else jnp
