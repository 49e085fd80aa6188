"""What the command line prints and writes: summaries and JSON files.

The library returns results; this module turns them into the lines a user reads and the
files a user keeps (output paths are checked by ``mjx_mppi._outputs``).
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

import numpy as np

from mjx_mppi._errors import ConfigError
from mjx_mppi._outputs import SCHEMA, write_atomic


class CliError(ConfigError):
    """A bad command-line input (e.g. an unwritable output path)."""


def check_viewer_url(value: str | None, option: str = "--connect") -> str | None:
    """A Rerun viewer's gRPC URL from ``value``: a URL as ``rerun --connect`` takes it
    (``rerun+http://HOST:PORT/proxy``, ``rerun+https://``, ``rerun://``) or a bare port of this
    machine; ``CliError`` otherwise."""
    if value is None:
        return None
    if value.isdigit() and 0 < int(value) < 65536:
        return f"rerun+http://127.0.0.1:{int(value)}/proxy"
    if value.startswith(("rerun://", "rerun+http://", "rerun+https://")) and value.rstrip(
        "/"
    ).endswith("/proxy"):
        return value
    raise CliError(
        f"{option} {value}: expected a viewer URL such as rerun+http://127.0.0.1:9876/proxy, or a "
        "port"
    )


def _strict(value):
    """``value`` with every non-finite float (no feasible sample: inf; a diagnostic not computed:
    NaN) replaced by None, which strict JSON readers accept."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def write_json(path: Path | None, summary: dict, option: str = "--json") -> None:
    """Write ``summary`` as indented, strict JSON to ``path`` (nothing if None), atomically
    (``outputs.write_atomic``), with ``schema`` first (``outputs.SCHEMA``: how a later run
    knows the file is ours to replace); non-finite numbers are written as null."""
    if path is not None:
        text = json.dumps(_strict({"schema": SCHEMA, **summary}), indent=2, allow_nan=False)
        write_atomic(option, path, text)


def device_fields(planner) -> dict:
    """The JAX backend, device count, sharding and MJX backend (jax or warp) the planner ran
    with."""
    import jax

    return {
        "backend": jax.default_backend(),
        "devices": jax.device_count(),
        "shard_samples": planner.execution.shard_samples,
        "mjx_backend": planner.execution.backend,
        "mjx_backend_reason": planner.backend_reason,
    }


def setting_fields(planner, initial_mean) -> dict:
    """The task and planner settings a run used that the command line can change: horizon,
    control period, control mode, sampling family, update rule, knots (None: one per control
    step) and spline, and the first mean (T, nu)."""
    return {
        "horizon": planner.task.horizon,
        "control_period": planner.task.control_period,
        "control_bounds": planner.task.control_bounds,
        "family": planner.algorithm.family_name,
        "algorithm": planner.algorithm.name,
        "knots": planner.sampling.knots,
        "spline": planner.sampling.spline,
        "initial_mean": np.asarray(initial_mean).tolist(),
    }


# Below this mean acceptance the command line says, in one line, why the samples are infeasible.
LOW_ACCEPTANCE = 0.01


def _share(fraction: float) -> str:
    """``every sample`` or ``37.0% of the samples`` (``99.8%``, never a rounded 100%)."""
    return "every sample" if fraction >= 1 else f"{_percent(fraction)} of the samples"


def _sigma_for_box(task, current: float) -> str:
    """`` (about S keeps half the samples ... inside)``, S the sigma at which half the samples
    around the centre of the control box stay inside (each of the m = T nu elements inside with
    probability 0.5^(1/m)); empty for an unbounded box or where ``current`` is already within
    10% of S or below it (the hint would repeat the value given)."""
    half = (task.ctrl_upper - task.ctrl_lower) / 2
    if not np.isfinite(half).all():
        return ""
    inside = 0.5 ** (1.0 / task.num_decisions)
    sigma = float(np.min(half)) / statistics.NormalDist().inv_cdf((1 + inside) / 2)
    if current <= 1.1 * sigma:
        return ""
    return f" (about {sigma:.3g} keeps half the samples around the box centre inside)"


def _control_box_hint(head: str, task, sigma: float) -> str:
    """The hint for samples outside the control box: a lower sigma, unless sigma already keeps
    half the samples around the box centre inside (then the mean sits at the box's edge, or the
    decisions are many for reject), and clip."""
    box = ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(task.ctrl_lower, task.ctrl_upper))
    lower = _sigma_for_box(task, sigma)
    if not lower and np.isfinite(task.ctrl_upper - task.ctrl_lower).all():
        return (
            f"{head} left the control box {box} (controls = reject) at sigma = {sigma:g}, "
            "which keeps half of them inside around the box centre: the mean sits at the "
            "box's edge or the decisions are many; use --controls clip, or fewer --knots"
        )
    return (
        f"{head} left the control box {box} (controls = reject): sigma = {sigma:g} is large "
        f"against it; lower --sigma{lower} or use --controls clip"
    )


def acceptance_hint(acceptance: float, infeasible: dict[str, float], task, algorithm) -> str | None:
    """One line naming the dominant cause of infeasibility (the largest fraction of samples in
    ``infeasible``, ``{cause: fraction}``) and the option to change, when the mean acceptance is
    below ``LOW_ACCEPTANCE``; None otherwise."""
    if acceptance >= LOW_ACCEPTANCE or not any(infeasible.values()):
        return None
    cause, fraction = max(infeasible.items(), key=lambda item: item[1])
    sigma = float(np.max(algorithm.sigma))
    head = (
        f"acceptance {100 * acceptance:.1f}% (below {100 * LOW_ACCEPTANCE:g}%): {_share(fraction)}"
    )
    if cause == "control bound":
        return _control_box_hint(head, task, sigma)
    if cause == "state bound":
        return (
            f"{head} left the state bounds ([bounds] qpos_*/qvel_* of the task file): widen them, "
            "lower --sigma "
            f"(now {sigma:g}), or give a nominal that stays inside with --initial-ctrl"
        )
    if cause == "collision":
        margin = task.obstacles.margin if task.obstacles is not None else 0.0
        return (
            f"{head} hit an obstacle (margin {margin:g}): lower --sigma (now {sigma:g}), raise "
            "--samples, or give "
            "a collision-free nominal with --initial-ctrl"
        )
    if cause == "Warp buffer overflow":
        return (
            f"{head} overflowed MuJoCo Warp's contact or constraint buffers (backend warp, sized "
            "per batch from "
            "its defaults): use --backend jax"
        )
    return (
        f"{head} had a non-finite rollout (the simulation diverged): lower --sigma (now {sigma:g}) "
        "or the "
        "MJCF timestep"
    )


def cause_hint(task, planner, acceptance, infeasible: dict[str, float]) -> str | None:
    """One line naming a cause that is not sigma, where the run shows it, else None:

    - the step size: a fixed or adaptive step eta > 1 (eta = 1 moves the mean to the samples'
      weighted average, MPPI's own step), after whose first update the acceptance fell below
      ``LOW_ACCEPTANCE`` from at least that at the first iteration (``acceptance``: per
      iteration);
    - the timestep: the samples leave the state bounds or diverge, and C MuJoCo's rollouts of
      the nominal controls moved by a thousandth of sigma do so too (no sigma would help).
    """
    acceptance = np.asarray(acceptance, float)
    policy = planner.algorithm.step_policy
    eta = float(getattr(planner.algorithm, "eta", 1.0))
    if (
        policy in ("fixed", "adaptive")
        and eta > 1
        and len(acceptance) > 1
        and acceptance[0] >= LOW_ACCEPTANCE
        and np.min(acceptance[1:]) < LOW_ACCEPTANCE
    ):
        return (
            f"the step size is the likely cause: after the first update with eta = {eta:g} "
            f"({policy}) the acceptance fell from {_percent(acceptance[0])} to "
            f"{_percent(np.min(acceptance[1:]))}; lower --eta (1 moves the mean to the samples' "
            "weighted average, MPPI's own step) or use --step-size lipschitz (the paper's rule)"
        )
    if np.mean(acceptance) >= LOW_ACCEPTANCE or not any(infeasible.values()):
        return None
    cause = max(infeasible.items(), key=lambda item: item[1])[0]
    if cause in ("state bound", "non-finite state") and _tiny_controls_fail(task, planner):
        dt = task.mj_model.opt.timestep
        return (
            f"the timestep is the likely cause: C MuJoCo's rollouts of the nominal controls moved "
            f"by a thousandth of sigma already leave the state bounds or diverge within the "
            f"horizon ({task.horizon} steps of {dt * task.control_period:g} s), which no sigma "
            f"fixes; lower the MJCF's <option timestep> (now {dt:g} s)"
        )
    return None


def _tiny_controls_fail(task, planner) -> bool:
    """Whether C MuJoCo's rollouts of the nominal ``ctrl0`` plus and minus sigma / 1000 leave the
    state bounds or become non-finite (MuJoCo's warnings kept off stderr)."""
    from mjx_mppi.baselines._baselines import state_responses
    from mjx_mppi.tasks._model_check import quiet_mujoco_warnings

    delta = float(np.max(planner.algorithm.sigma)) / 1000
    controls = np.stack([task.ctrl0 + delta, task.ctrl0 - delta])
    with quiet_mujoco_warnings() as warnings:
        states = state_responses(task, controls)
    lower = np.concatenate([task.qpos_lower, task.qvel_lower])
    upper = np.concatenate([task.qpos_upper, task.qvel_upper])
    outside = ~np.isfinite(states) | (states < lower) | (states > upper)
    return bool(warnings) or bool(outside.any())


def update_fields(status) -> dict:
    """``updates_applied`` and ``updates_skipped`` ({why: count}) from a run's per-iteration
    status codes (``datatypes.STATUS_NAMES``)."""
    from mjx_mppi.core._types import OK, STATUS_NAMES

    status = np.asarray(status)
    return {
        "updates_applied": int(np.sum(status == OK)),
        "updates_skipped": {
            name: int(np.sum(status == code)) for code, name in STATUS_NAMES.items() if code != OK
        },
    }


def no_result(summary: dict) -> str | None:
    """Why a finished run left nothing to use (the command line then exits with status 3), in one
    sentence with the fix, or None: every update was skipped (the plan is the initial mean), no
    MPC step was executed, the plant (C MuJoCo or MJX) diverged, or the episode stopped for want
    of a feasible plan (the reason names the constraints). Stored as the summary's
    ``no_result``."""
    hint = summary.get("acceptance_hint")
    if "plant" in summary:
        if summary["plant_diverged"] or summary.get("no_feasible_plan"):
            return summary["reason"]
        if summary["steps"] == 0:
            return f"no MPC step was executed: {summary['reason']}" + (f"; {hint}" if hint else "")
        if summary["updates_applied"] == 0:
            return (
                f"every one of the {summary['updates_run']} updates of the episode was skipped, so "
                "each plan was the "
                "warm-started initial mean"
                + (f"; {hint}" if hint else "; raise --temperature or lower --sigma")
            )
        return None
    if summary["updates_applied"]:
        return None
    causes = ", ".join(
        f"{name} {count}" for name, count in summary["updates_skipped"].items() if count
    )
    return (
        f"every one of the {summary['iterations']} updates was skipped ({causes}), so the plan is "
        "the initial mean"
        + (f"; {hint}" if hint else "; raise --temperature or lower --sigma or --eta")
    )


def _acceptance_line(label: str, summary: dict) -> str:
    """``acceptance  x% <label> (infeasible: cause y%, ...)`` with every cause that occurred."""
    shares = {k: f for k, f in summary["infeasible_by_cause"].items() if f > 0}
    causes = ", ".join(f"{name} {_percent(fraction)}" for name, fraction in shares.items())
    # A sample may be infeasible for several causes at once: the shares then overlap.
    head = "infeasible, overlapping causes" if sum(shares.values()) > 1.0005 else "infeasible"
    return f"acceptance      {100 * summary['mean_acceptance']:.1f}% {label}" + (
        f" ({head}: {causes})" if causes else ""
    )


def _percent(fraction: float) -> str:
    """``fraction`` as a percentage of one decimal that never rounds to 0% or 100% unless it is
    (0.998 is "99.8%", 0.9999 is ">99.9%")."""
    text = f"{100 * fraction:.1f}%"
    if fraction < 1 and text == "100.0%":
        return ">99.9%"
    if fraction > 0 and text == "0.0%":
        return "<0.1%"
    return text


def qp_optimum(task) -> float | None:
    """The exact QP optimum f* (CVXPY) of a linear-quadratic task; None for any other. CVXPY is
    slow to import: the command computes it before planning."""
    from mjx_mppi._errors import TaskError
    from mjx_mppi.baselines._baselines import lqr_qp, solve_qp

    if task.obstacles is not None or not task.is_quadratic:
        return None
    try:
        return solve_qp(lqr_qp(task))[1]
    except TaskError:
        return None


def qp_gap(f_star: float | None, costs: dict[str, float]) -> dict:
    """``{name: cost - f*}`` for each cost, and ``qp_optimum = f*`` (`qp_optimum`); empty when
    ``f_star`` is None."""
    if f_star is None:
        return {}
    return {"qp_optimum": f_star, **{name: cost - f_star for name, cost in costs.items()}}


def _cost_line(label: str, cost: float, feasible: bool | None, gap: float | None) -> str:
    """``label  cost  (feasible; gap g)`` for the plan summary."""
    notes = [] if feasible is None else ["feasible" if feasible else "INFEASIBLE"]
    if gap is not None:
        notes.append(f"gap {gap:.3g}")
    return f"{label:<16}{cost:.6g}" + (f"  ({'; '.join(notes)})" if notes else "")


def _applied_line(summary: dict) -> str:
    """Which plan the episode applied: the mean, the best sample, the fallback candidate."""
    steps, best, fallback = (
        summary["steps"],
        summary["best_sample_steps"],
        summary["fallback_steps"],
    )
    infeasible = summary["infeasible_steps_applied"]
    return (
        f"plan applied    plan_choice = {summary['plan_choice']}, on_infeasible = "
        f"{summary['on_infeasible']}: the mean at {steps - best - fallback} of {steps} steps"
        + (f" ({infeasible} of them infeasible)" if infeasible else "")
        + f", the best feasible candidate (a sample or an earlier iteration's mean) at {best}, "
        f"and, the mean being infeasible, at {fallback}"
    )


def print_plan_summary(summary: dict) -> None:
    """Print the ``mjx-mppi plan`` summary (one fact a line): the plan applied, and the mean's
    and the best sample's cost and gap side by side, whichever was applied."""
    applied = {
        "mean": "the mean",
        "best_sample": "the best sample",
        "earlier_mean": "the best candidate: the mean of an earlier iteration",
    }[summary["applied"]]
    lines = [
        f"task            {summary['task']}",
        f"plan applied    {applied} (plan_choice = {summary['plan_choice']}); "
        f"{'feasible' if summary['feasible'] else 'INFEASIBLE'}",
        _cost_line(
            "mean cost", summary["mean_cost"], summary["mean_feasible"], summary.get("mean_gap")
        ),
        _cost_line("best sample", summary["best_sample_cost"], None, summary.get("best_sample_gap"))
        + ("" if np.isfinite(summary["best_sample_cost"]) else "  (no sample was feasible)"),
    ]
    if "qp_optimum" in summary:
        lines.append(f"QP optimum      {summary['qp_optimum']:.6g}  (CVXPY)")
    lipschitz = summary["lipschitz"]
    lines += [
        f"iterations      {summary['iterations']}{'  (converged)' if summary['converged'] else ''}"
        + ("  (interrupted)" if summary["interrupted"] else "")
        + (
            "  (stopped: the recording could not be written)"
            if "recording_error" in summary
            else ""
        ),
        f"update rule     {summary['algorithm']} (family {summary['family']}{_knots(summary)}); "
        f"final sigma {summary['final_sigma']:.4g} "
        "(root mean square)",
        _acceptance_line("mean over iterations", summary),
        f"step size       {summary['step_size']:.4g} ({summary['step_size_policy']}"
        + (f", L = {lipschitz:.4g} unconstrained" if lipschitz is not None else "")
        + ")",
        f"local L_hat     {summary['lipschitz_local']:.4g} at the final iterate (feasible samples' "
        "tilted covariance)",
        f"wall time       {summary['wall_time_s']:.2f} s (compilation included)",
        _backend_line(summary),
    ]
    if any(summary["updates_skipped"].values()):
        skipped = ", ".join(
            f"{name} {count}" for name, count in summary["updates_skipped"].items() if count
        )
        after = next(i for i, line in enumerate(lines) if line.startswith("iterations")) + 1
        lines.insert(
            after,
            f"updates         {summary['updates_applied']} of {summary['iterations']} applied "
            f"(skipped: {skipped})",
        )
    _result_lines(summary, lines)


def _backend_line(summary: dict) -> str:
    """The MJX backend the rollouts stepped with, and why (``backend = "auto"``'s choice)."""
    name = {"jax": "MJX-JAX", "warp": "MJX-Warp"}[summary["mjx_backend"]]
    return f"backend         {name} ({summary['mjx_backend_reason']})"


def _result_lines(summary: dict, lines: list[str]) -> None:
    """Print ``lines``, then the recording and the reason the run has no result, if any."""
    if "recording" in summary:
        lines.append(f"recording       {summary['recording']}")
    if summary.get("no_result"):
        lines.append(f"result          NONE: {summary['no_result']}")
    print("\n".join(lines))


def _knots(summary: dict) -> str:
    """ ", 8 cubic knots" where the plan lives on spline knots; "" for one decision per step."""
    return (
        f", {summary['knots']} {summary['spline']} knots"
        if summary.get("knots") is not None
        else ""
    )


def print_mpc_summary(summary: dict) -> None:
    """Print the ``mjx-mppi mpc`` summary (one fact a line)."""
    lines = [
        f"task            {summary['task']} (plant: {summary['plant']}, K = "
        f"{summary['iterations_per_step']}, "
        f"update rule {summary['algorithm']}{_knots(summary)})",
        f"outcome         {'success' if summary['success'] else 'FAILED'}: {summary['reason']}",
        f"steps           {summary['steps']}"
        + (
            f" ({summary['updates_applied']} of {summary['updates_run']} updates applied)"
            if summary["updates_applied"] < summary["updates_run"]
            else ""
        ),
        f"collisions      {summary['collisions']} (min clearance {summary['min_clearance']:.3g})",
        _acceptance_line("mean", summary),
        _applied_line(summary),
        f"plan cost       {summary['average_plan_cost']:.6g} average over steps (the plan applied; "
        "mean "
        f"{summary['average_mean_cost']:.6g}, best sample "
        f"{summary['average_best_sample_cost']:.6g})",
        f"executed cost   {summary['executed_cost']:.6g}",
        f"wall time       {summary['wall_time_s']:.2f} s ({1e3 * summary['time_per_step_s']:.1f} "
        "ms per step; "
        f"compilation {summary['compile_time_s']:.1f} s excluded)",
        _backend_line(summary),
        *_iteration_lines(summary),
        *_realtime_lines(summary),
    ]
    _result_lines(summary, lines)


def _iteration_lines(summary: dict) -> list[str]:
    """The iterations per step under a deadline (none without one)."""
    if summary.get("deadline_ms") is None or summary.get("iterations_min") is None:
        return []
    return [
        f"iterations      {summary['iterations_min']} to {summary['iterations_max']} per step "
        f"(mean {summary['iterations_mean']:.1f}, at most K = {summary['iterations_per_step']}) "
        f"within the {summary['deadline_ms']:g} ms deadline; "
        f"{_count(summary.get('deadline_misses', 0), 'step')} over it"
    ]


def _count(n: int, noun: str) -> str:
    """``"1 step"``, ``"3 steps"``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _realtime_lines(summary: dict) -> list[str]:
    """The real-time episode's rates and delays (none for a synchronous one)."""
    stats = summary.get("realtime_stats")
    if not stats or not stats["replans"]:
        return []
    rate = 1.0 / summary["control_period_s"]
    compensated = "compensated" if stats["compensate_delay"] else "not compensated"
    return [
        f"replanning      {stats['replan_rate_hz']:.1f} Hz ({stats['replans']} replans; control "
        f"rate {rate:.3g} Hz), {stats['planning_ms_mean']:.1f} ms per replan",
        f"delay           {stats['delay_ms_mean']:.1f} ms mean, {stats['delay_ms_p95']:.1f} ms "
        f"p95 from a state to the plan using it ({compensated})",
        f"plant           {stats['plant_late_steps']} of {stats['plant_steps']} physics steps over "
        f"one timestep late (at most {stats['plant_lateness_ms_max']:.1f} ms)",
    ]
