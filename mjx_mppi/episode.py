"""What a closed-loop episode returns and why it stopped, shared by both plants.

``MpcResult`` is one episode on the host; ``episode_result`` builds it from per-step columns
(the executed cost and the collision count computed once, here); ``stop_reason`` is the one
place the stop sentences are written; ``goal_coordinates`` resolves the goal test.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from mjx_mppi.config import MpcConfig
from mjx_mppi.errors import HyperparameterError
from mjx_mppi import validate
from mjx_mppi.rollout import VIOLATION_NAMES
from mjx_mppi.task import Task, Trajectory

# Why an episode stopped, written once for both plants (``stop_reason``).
STEP_LIMIT, GOAL_REACHED, NO_FEASIBLE_PLAN, NON_FINITE_PLANT = 0, 1, 2, 3


def stop_reason(code: int, step: int, config: MpcConfig) -> str:
    """The sentence for stop ``code`` at MPC step ``step`` (0-based)."""
    return {
        STEP_LIMIT: f"step limit ({config.max_steps}) reached",
        GOAL_REACHED: f"goal reached within {config.goal_tolerance} at MPC step {step}",
        NO_FEASIBLE_PLAN: f"no feasible plan at MPC step {step}: stopped instead of applying an infeasible control",
        NON_FINITE_PLANT: f"the plant state became non-finite at MPC step {step}",
    }[code]


class MpcResult(NamedTuple):
    """One closed-loop episode (S = MPC steps run), numpy on the host.

    qpos (S+1, nq), qvel (S+1, nv): the executed plant states; controls (S, nu): applied
    decision controls; body_pos (S+1, 3): executed path of the task's body; plan_cost (S,):
    cost of the chosen plan at each step; plan_feasible (S,); mean_cost (S,), best_sample_cost
    (S,): the final mean's cost and the best feasible sample's (inf if none) at each step,
    whichever was applied; plan_from_mean (S,): the plan
    applied was the family's mean (False: the best sample, only under plan_choice="best");
    plan_body_pos (S, T+1, 3);
    acceptance (S,): mean sample acceptance over the step's iterations; infeasible (S, 4): the
    fraction of samples infeasible for each cause (``rollout.VIOLATION_NAMES``), mean over the
    step's iterations; iterations (S,);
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
    mean_cost: np.ndarray
    best_sample_cost: np.ndarray
    plan_from_mean: np.ndarray
    plan_body_pos: np.ndarray
    acceptance: np.ndarray
    infeasible: np.ndarray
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
            "best_sample_steps": int(np.sum(~self.plan_from_mean)),
            "executed_cost": self.executed_cost,
            "collisions": self.collisions,
            "min_clearance": float(np.min(self.clearance)) if self.steps else math.inf,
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
STEP_COLUMNS = ("qpos", "qvel", "controls", "body_pos", "plan_cost", "plan_feasible", "mean_cost", "best_sample_cost",
                "plan_from_mean", "plan_body_pos",
                "acceptance", "infeasible", "iterations", "clearance", "step_time")


def episode_result(task: Task, columns: dict[str, Any], *, success: bool, reason: str,
                   wall_time: float, compile_time: float) -> MpcResult:
    """An ``MpcResult`` from its ``STEP_COLUMNS`` (states with the start first, S + 1 rows;
    the rest S rows), with the executed cost and the collision count computed here."""
    c = {k: np.asarray(columns[k]) for k in STEP_COLUMNS}
    controls = c["controls"].reshape(-1, task.nu)
    clearance = c["clearance"].astype(np.float64)
    executed = 0.0
    if len(controls):
        traj = Trajectory(qpos=jnp.asarray(c["qpos"]), qvel=jnp.asarray(c["qvel"]),
                          controls=jnp.asarray(controls), body_pos=jnp.asarray(c["body_pos"]))
        executed = float(task.cost(traj))
    margin = task.obstacles.margin if task.obstacles is not None else 0.0
    return MpcResult(
        qpos=c["qpos"], qvel=c["qvel"], controls=controls, body_pos=c["body_pos"],
        plan_cost=c["plan_cost"].astype(np.float64), plan_feasible=c["plan_feasible"].astype(bool),
        mean_cost=c["mean_cost"].astype(np.float64), best_sample_cost=c["best_sample_cost"].astype(np.float64),
        plan_from_mean=c["plan_from_mean"].astype(bool),
        plan_body_pos=c["plan_body_pos"].reshape(-1, task.horizon + 1, 3),
        acceptance=c["acceptance"].astype(np.float64),
        infeasible=c["infeasible"].reshape(-1, len(VIOLATION_NAMES)).astype(np.float64), iterations=c["iterations"].astype(np.int64),
        clearance=clearance, collisions=int(np.sum(clearance < margin)), success=success, reason=reason,
        executed_cost=executed, step_time=c["step_time"].astype(np.float64), wall_time=wall_time,
        compile_time=compile_time,
    )


def goal_coordinates(task: Task, config: MpcConfig) -> np.ndarray:
    """The qpos indices of the goal test: the config's, else every qpos with a cost weight."""
    coords = np.flatnonzero(task.qpos_weight > 0) if config.goal_coordinates is None else np.asarray(config.goal_coordinates)
    if coords.size == 0 or coords.max() >= task.mj_model.nq:
        raise HyperparameterError(
            f"goal_coordinates {coords.tolist()} must be qpos indices below nq = {task.mj_model.nq}; "
            "set [mpc] goal_coordinates or give the task a qpos cost weight"
        )
    return coords


def first_mean(task: Task, config: MpcConfig) -> np.ndarray:
    """The episode's first mean (T, nu): ``config.initial_mean`` ((nu,) held over the horizon, or
    (T, nu)), checked against the task's shape and, under ``controls = "reject"``, its control
    box (``HyperparameterError``); else the task's nominal ``ctrl0``."""
    if config.initial_mean is None:
        return task.ctrl0
    return validate.control_sequence("MpcConfig.initial_mean", config.initial_mean, task.horizon, task.ctrl_lower,
                                     task.ctrl_upper, reject=task.control_bounds == "reject")
