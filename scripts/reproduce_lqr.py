"""Reproduce the paper's LQR figure (section 5.1, fig:LQR) over seeds: optimality gap of MPPI's
iterate.

Three panels on the constrained double-integrator LQR (``load_task("double_integrator")``,
cost ``J = sum_t ||x_t||^2 + ||u_t||^2``), N = 1000 antithetic samples, mean initialised at
zero, ``--iterations`` updates (20,000 as in the appendix), ``--seeds`` PRNG seeds (default 10:
seeds ``--seed`` .. ``--seed + seeds - 1``):

- left: tau = 1 and two sampling variances Sigma = sigma^2 I with very different L_Sigma;
- middle: Sigma = 1e-4 I and two temperatures;
- right: multi-step MPPI (eta = 1/L_Sigma, Sigma = 1e-4 I, tau = 1) against the appendix's
  finite-difference baseline (perturbation std 1e-3, N = 1000, projection onto C) from u = 0.

In the left and middle panels each setting is run with the paper's two step sizes, eta = 1
(classical MPPI, dash-dot) and eta = 1/L_Sigma (solid), plus this project's adaptive step
(dotted, beyond the paper). L_Sigma is the appendix's closed form
``1 - tau / (tau + sigma^2 lambda_max(Q))`` with Q the Hessian of J; it is exact for the
unconstrained quadratic and ignores the feasible set C, so the script also reports the local
constrained estimate ``Planner.local_lipschitz`` (L_hat from the feasible samples' tilted
covariance) at every curve's final iterate, and flags where eta = 1/L_Sigma exceeds Theorem 2's
guarantee eta < 2 / L_hat.

What is plotted (every curve is over the seeds): the solid/dash-dot/dotted line is the mean over
seeds of the ITERATE's gap ``f(mu_k) - f*`` (``plan_choice="mean"``, what the paper studies:
the QP objective of the mean, f* the CVXPY optimum), the shaded band its 95 % t-interval over
seeds (mean +- t_{0.975, S-1} s / sqrt(S)); the thin dashed line of the same colour is the mean
over seeds of the best single feasible sample seen so far (``min_{j<k}`` of the iteration's best
sample cost, minus f*): NOT the iterate, only what ``plan_choice="best"`` could apply. The mean
may leave C when eta > 1, so its feasibility (fraction of seeds) is recorded beside every gap.

Stopping rule (``Settings().replace(tolerance=...)``: the K-loop stops once ``||grad F_hat||_P <=
tolerance``): the tolerance is fixed by this rule, stated before any result: the smallest round
value (1, 2 or 5 times a power of ten) at or above the largest, over seeds, of the median of
``||grad F_hat||_P`` over the last 10 % of iterations of the eta = 1/L_Sigma run at the paper's
setting (sigma^2 = 1e-4, tau = 1). Every seed's gradient norm is at or below its own tail median
on half of the tail, so every seed reaches the tolerance. The planner is then run again with that
tolerance (vmapped over seeds, one ``optimize`` call of up to K iterations) and the script
reports, per seed and as mean and 95 % t-interval, the iterations saved (K minus the iterations
run) and the gap paid (gap of the stopped iterate minus gap of the iterate after all K), and
checks that the stopped iterate is the full run's iterate at the same iteration.

Finite differences: the appendix's step 1e-3 is just above the stability limit
``2 / lambda_max(Q) = 9.8e-4`` of gradient descent on J, so that run oscillates along the
stiffest direction, held in C only by the projection. The appendix writes the LQR objective
with a factor 1/2 (``1/2 x'Qx + 1/2 u'Ru``), on which a step of 1e-3 is a step of 5e-4 on J;
that stable run is shown too. Both project with CVXPY (``FeasibleSetProjection``, Clarabel)
every iteration, about 1.5 ms each, one seed per job, the jobs spread over ``--workers``
processes (CPU only); their cost is the QP objective (checked equal to the linear rollout's).

Rollouts: NOT MJX. The MJX rollout costs about 16 ms per iteration here, so 20,000 iterations
on nine curves and ten seeds would take hours; the planner instead runs on a pure-JAX linear
model of the same dynamics (``scripts/lqr_linear_rollout.py``: ``x = M u + F x0`` from the QP
that ``lqr_qp`` measures from C MuJoCo rollouts of the task's model, with the library's cost and
feasibility rules), vmapped over
curves and seeds. The script first checks that model against the MJX rollout (costs and
feasibility on random controls, and 20 planner iterations giving the same means) and records
the check in the JSON.

Precision: float64 (``jax_enable_x64``, set here and not by the library), so that small gaps
are not float32 rounding.

Outputs (``--out``, default docs/; the JSON in ``--results``, default benchmarks/results/):
lqr_figure.png, lqr_figure.json, lqr_results.md; every
number there says whether it is the iterate or the best sample, over how many seeds, and on
which machine. The verdicts in lqr_results.md are computed from the numbers (see ``verdicts``).
``--quick`` (50 iterations) is a smoke test of the whole pipeline.
Usage: ``python scripts/reproduce_lqr.py [--iterations 20000] [--seeds 10] [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import functools
import json
import multiprocessing
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats
from tqdm import tqdm

from benchmarks.machine import machine_info
from lqr_linear_rollout import make_linear_rollout
from mjx_mppi import MPPI, Planner, Settings, load_task
from mjx_mppi.baselines import _baselines as baselines
from mjx_mppi.core._step_size import lipschitz_constant

REPO = Path(__file__).resolve().parents[1]
NUM_SAMPLES = 1000
# Left panel: tau = 1; sigma^2 = 1e-4 gives L_Sigma ~ 0.17 (eta = 1 is conservative),
# sigma^2 = 1e-2 gives L_Sigma ~ 0.95 (eta = 1/L ~ 1.05, so both rules nearly coincide).
LEFT_TEMPERATURE = 1.0
LEFT_SIGMA_SQ = (1e-4, 1e-2)
# Middle panel: Sigma = 1e-4 I; tau = 10 lowers L_Sigma to ~ 0.02, tau = 1 is the left's 0.17.
MIDDLE_SIGMA_SQ = 1e-4
MIDDLE_TEMPERATURES = (1.0, 10.0)
SETTINGS = {
    "left": tuple((s, LEFT_TEMPERATURE) for s in LEFT_SIGMA_SQ),
    "middle": tuple((MIDDLE_SIGMA_SQ, t) for t in MIDDLE_TEMPERATURES),
}
# The paper's setting, compared with finite differences in the right panel.
PAPER_SETTING = (MIDDLE_SIGMA_SQ, LEFT_TEMPERATURE)
POLICIES = ("mppi", "lipschitz", "adaptive")
POLICY_LABEL = {"mppi": "eta = 1", "lipschitz": "eta = 1/L", "adaptive": "adaptive"}
POLICY_STYLE = {"mppi": "-.", "lipschitz": "-", "adaptive": ":"}
# The best sample seen (not the iterate) is drawn dashed and thin in its curve's colour.
BEST_STYLE = "--"
# Bands and intervals over seeds: two-sided Student-t interval of the mean at this level.
CONFIDENCE = 0.95
# Stopping-rule tolerance: the smallest 1-2-5 round value >= the largest per-seed median of
# ||grad F_hat||_P over the last TAIL_FRACTION of the eta = 1/L run at PAPER_SETTING.
ROUND_MANTISSAS = (1.0, 2.0, 5.0)
CHECKPOINTS = (100, 1000, 20000)
# The appendix's finite-difference baseline, at its step on J and on J/2 (see the docstring).
FD_PERTURBATION = 1e-3
FD_STEPS = (1e-3, 5e-4)
# Speed is measured as the first iteration whose gap is within TARGET_FACTOR of the largest
# tail (the median gap over the last TAIL_FRACTION of iterations) among the setting's curves:
# the tails are set by Sigma and tau (a stationary point of F, not u*), so the checkpoint gaps
# at 20,000 compare noise around one plateau. Differences under TIE_BAND count as ties.
TARGET_FACTOR = 2.0
TAIL_FRACTION = 0.1
TIE_BAND = 0.1
# Updates per jitted call: large enough that dispatch is negligible, small enough for the bar.
CHUNK = 500
VERIFY_ITERATIONS = 20
CURVE_POINTS = 150


@dataclasses.dataclass(frozen=True)
class Run:
    """One MPPI curve: a step-size policy at one (sigma^2, tau), and the panels showing it."""

    policy: str
    sigma_sq: float
    temperature: float
    panels: tuple[str, ...]


def make_runs() -> list[Run]:
    """The distinct (policy, sigma^2, tau) curves; the paper's setting appears in all panels."""
    panels: dict[tuple[str, float, float], list[str]] = {}
    for policy in POLICIES:
        for panel, settings in SETTINGS.items():
            for sigma_sq, tau in settings:
                panels.setdefault((policy, sigma_sq, tau), []).append(panel)
    panels[("lipschitz", *PAPER_SETTING)].append("right")
    return [Run(policy, s, t, tuple(p)) for (policy, s, t), p in panels.items()]


def config_for(run: Run, seed: int) -> Settings:
    """The planner configuration of one curve (the paper's N = 1000 antithetic samples)."""
    return Settings().replace(
        num_samples=NUM_SAMPLES,
        temperature=run.temperature,
        sigma=float(np.sqrt(run.sigma_sq)),
        step_size=run.policy,
        antithetic=True,
        seed=seed,
    )


def batch_objective(qp, controls) -> np.ndarray:
    """The QP objective (the rollout cost) of a batch (..., T, nu) of control sequences, (...)."""
    u = np.asarray(controls, np.float64)
    u = u.reshape(*u.shape[:-2], -1)
    return 0.5 * np.einsum("...i,ij,...j->...", u, qp.Q, u) + u @ qp.c + qp.constant


def t_interval(values, axis=0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, low, high): the ``CONFIDENCE`` Student-t interval of the mean over ``axis`` (seeds).

    With one seed the interval is the single value (no spread to estimate). NaN entries are
    dropped per position (a seed that never reached a target, say).
    """
    values = np.asarray(values, np.float64)
    count = np.sum(np.isfinite(values), axis=axis)
    mean = np.nanmean(values, axis=axis) if values.size else np.nan
    spread = np.nanstd(values, axis=axis, ddof=1) if np.max(count) > 1 else np.zeros_like(mean)
    half = (
        stats.t.ppf(0.5 + CONFIDENCE / 2, np.maximum(count - 1, 1))
        * spread
        / np.sqrt(np.maximum(count, 1))
    )
    half = np.where(count > 1, half, 0.0)
    return mean, mean - half, mean + half


def interval_record(values) -> dict:
    """Mean, t-interval and per-seed values of a per-seed scalar, for the JSON."""
    values = np.asarray(values, np.float64)
    mean, low, high = t_interval(values)
    return dict(
        mean=float(mean), ci95=[float(low), float(high)], per_seed=[float(v) for v in values]
    )


def interval_text(entry: dict, fmt: str = ".3g") -> str:
    """``mean [low, high]`` of an ``interval_record``."""
    low, high = entry["ci95"]
    return f"{entry['mean']:{fmt}} [{low:{fmt}}, {high:{fmt}}]"


def verify_linear_rollout(task, qp, linear_rollout, *, seed: int) -> dict:
    """Check the linear model against MJX; raise ``RuntimeError`` if they disagree.

    Costs and violation bits are compared where the controls are inside their bounds: outside,
    MuJoCo clamps ctrl to ctrlrange while the linear model does not, and both reject the sample
    anyway. Then ``VERIFY_ITERATIONS`` planner updates from the same seed must give the same means.
    """
    from mjx_mppi.sim import make_rollout
    from mjx_mppi.sim._rollout import CONTROL_BOUND

    rng = np.random.default_rng(seed)
    # Spreads chosen so that about half the sequences are feasible and every violation kind occurs.
    shape = (task.horizon, task.nu)
    controls = np.concatenate(
        [rng.normal(0.0, 0.3, (192, *shape)), rng.normal(0.0, 0.8, (64, *shape))]
    )
    mjx_out = make_rollout(task)(controls)
    start = (jnp.asarray(task.qpos0), jnp.asarray(task.qvel0))
    lin_out = jax.jit(linear_rollout)(jnp.asarray(controls), *start)
    in_bounds = ~((controls < task.ctrl_lower) | (controls > task.ctrl_upper)).any(axis=(1, 2))
    mjx_cost, lin_cost = np.asarray(mjx_out.cost)[in_bounds], np.asarray(lin_out.cost)[in_bounds]
    cost_error = float(np.max(np.abs(mjx_cost - lin_cost) / np.abs(mjx_cost)))
    # The finite-difference jobs evaluate the QP objective in numpy: it must be the same cost.
    all_lin_cost = np.asarray(lin_out.cost)
    objective_error = float(
        np.max(np.abs(batch_objective(qp, controls) - all_lin_cost) / np.abs(all_lin_cost))
    )
    mjx_violation, lin_violation = np.asarray(mjx_out.violation), np.asarray(lin_out.violation)
    feasible_agree = bool(
        np.array_equal(np.asarray(mjx_out.feasible), np.asarray(lin_out.feasible))
    )
    violation_agree = bool(
        np.array_equal(mjx_violation[in_bounds], lin_violation[in_bounds])
        and np.array_equal(mjx_violation & CONTROL_BOUND, lin_violation & CONTROL_BOUND)
    )

    sigma_sq, tau = PAPER_SETTING
    eta = 1.0 / float(lipschitz_constant(qp.Q, np.full(task.num_decisions, sigma_sq), tau))
    config = Settings().replace(
        num_samples=NUM_SAMPLES,
        temperature=tau,
        sigma=float(np.sqrt(sigma_sq)),
        step_size="fixed",
        eta=eta,
        seed=seed,
    )
    means = []
    for rollout in (None, linear_rollout):
        planner = Planner(task, config, rollout=rollout)
        state, info = planner.optimize(planner.init(), num_iterations=VERIFY_ITERATIONS)
        means.append(np.concatenate([np.asarray(info.mean), np.asarray(state.theta)[None]]))
    mean_error = float(np.max(np.abs(means[0] - means[1])))
    report = dict(
        random_controls=len(controls),
        in_bounds=int(in_bounds.sum()),
        feasible_fraction=float(np.mean(np.asarray(mjx_out.feasible))),
        max_relative_cost_error=cost_error,
        max_relative_qp_objective_error=objective_error,
        feasibility_agrees=feasible_agree,
        violation_bits_agree=violation_agree,
        planner_iterations=VERIFY_ITERATIONS,
        planner_eta=eta,
        max_mean_error=mean_error,
    )
    if not (
        cost_error < 1e-9
        and objective_error < 1e-9
        and feasible_agree
        and violation_agree
        and mean_error < 1e-9
    ):
        raise RuntimeError(f"the linear rollout disagrees with MJX: {report}")
    return report


def run_mppi(
    task, runs: list[Run], linear_rollout, iterations: int, seeds: list[int], qp, f_star: float
) -> dict[Run, dict]:
    """Run every curve for every seed, vmapped over (run, seed) pairs that share a program.

    A planner closes over the policy only to choose between a constant step (in the state) and
    the adaptive one, so the ``mppi`` and ``lipschitz`` runs share one program and the
    ``adaptive`` runs another; each program is vmapped over its runs times the seeds (the PRNG
    key lives in the state, ``init(seed=s)``). Each run's state comes from its own ``Planner``,
    so eta = 1/L is the library's ``lipschitz`` policy (finite-difference Hessian of the rollout).
    Returns, per run, (S, K+1) arrays over seeds: the iterate's gap (mu_0..mu_K), its
    feasibility and the best-sample-seen gap (NaN at k = 0); (S, K) step sizes and
    ||grad F_hat||_P; the (S,) local L_hat at the final iterate; the planner's L_Sigma; and
    for the eta = 1/L run at the paper's setting the iterates themselves, (S, K+1, T, nu).
    """

    def gap(u):
        return batch_objective(qp, u) - f_star

    planners = {
        run: Planner(task, config_for(run, seeds[0]), rollout=linear_rollout) for run in runs
    }
    num_seeds = len(seeds)
    results = {}
    for adaptive in (False, True):
        group = [run for run in runs if (run.policy == "adaptive") == adaptive]
        program = planners[group[0]]
        # Row r * S + s: run r of the group, seed s.
        state = jax.tree.map(
            lambda *leaves: jnp.stack(leaves),
            *(planners[run].init(seed=seed) for run in group for seed in seeds),
        )
        # One compiled program per chunk length (at most two: CHUNK and the remainder).
        compiled = {}
        gaps, feasible, steps, best, grads, means = [], [], [], [], [], []
        keep = [
            i
            for i, run in enumerate(group)
            if (run.policy, run.sigma_sq, run.temperature) == ("lipschitz", *PAPER_SETTING)
        ]
        kept_rows = (
            np.concatenate([np.arange(i * num_seeds, (i + 1) * num_seeds) for i in keep])
            if keep
            else None
        )
        label = "adaptive step" if adaptive else "eta = 1 and 1/L"
        with tqdm(
            total=iterations,
            desc=f"MPPI, {label} ({len(group)} curves x {num_seeds} seeds)",
            unit="it",
        ) as bar:
            done = 0
            while done < iterations:
                count = min(CHUNK, iterations - done)
                if count not in compiled:
                    compiled[count] = jax.jit(
                        jax.vmap(functools.partial(program.optimize, num_iterations=count))
                    )
                state, info = compiled[count](state)
                chunk_means = np.asarray(info.mean)
                gaps.append(gap(chunk_means))
                if kept_rows is not None:
                    means.append(chunk_means[kept_rows])
                feasible.append(np.asarray(info.mean_feasible))
                steps.append(np.asarray(info.step_size))
                best.append(np.asarray(info.best_sample_cost))
                grads.append(np.asarray(info.grad_norm))
                done += count
                bar.update(count)
        final = np.asarray(state.theta)
        final_out = jax.vmap(program.rollout, in_axes=(0, 0, 0))(
            final[:, None], state.qpos0, state.qvel0
        )
        gaps = np.concatenate([*gaps, gap(final)[:, None]], axis=1)
        feasible = np.concatenate([*feasible, np.asarray(final_out.feasible)], axis=1)
        steps = np.concatenate(steps, axis=1)
        grads = np.concatenate(grads, axis=1)
        # The best feasible sample seen before iterate k (none before the first update).
        best_seen = np.minimum.accumulate(np.concatenate(best, axis=1), axis=1)
        best_gap = np.concatenate(
            [np.full((len(best_seen), 1), np.nan), best_seen - f_star], axis=1
        )
        local = np.asarray(jax.vmap(program.local_lipschitz)(state))
        for i, run in enumerate(group):
            rows = slice(i * num_seeds, (i + 1) * num_seeds)
            results[run] = dict(
                gap=gaps[rows],
                feasible=feasible[rows].astype(bool),
                best_gap=best_gap[rows],
                step_size=steps[rows],
                grad_norm=grads[rows],
                local_lipschitz=local[rows],
                planner_lipschitz=planners[run].lipschitz,
            )
            if i in keep:
                results[run]["means"] = np.concatenate([*means, final[rows][:, None]], axis=1)
    return results


def tolerance_rule(grad_norm: np.ndarray) -> tuple[float, list[float]]:
    """(tolerance, per-seed tail medians) by the rule in the docstring, from (S, K) norms."""
    tails = [float(np.median(g[-max(1, int(TAIL_FRACTION * len(g))) :])) for g in grad_norm]
    worst = max(tails)
    exponent = int(np.floor(np.log10(worst)))
    for power in (exponent, exponent + 1):
        for mantissa in ROUND_MANTISSAS:
            value = mantissa * 10.0**power
            if value >= worst * (1 - 1e-12):
                return float(value), tails
    raise AssertionError("unreachable")


def run_stopping_rule(
    task,
    linear_rollout,
    iterations: int,
    seeds: list[int],
    tolerance: float,
    full: dict,
    qp,
    f_star,
) -> dict:
    """Run eta = 1/L at the paper's setting with ``tolerance`` for every seed (one vmapped
    ``optimize`` of up to K iterations) and compare with the full run ``full``.

    Returns per-seed iterations run and saved, the gap of the stopped iterate and of the
    full run's final iterate, the gap paid, and the check that the stopped iterate equals the
    full run's iterate at the same iteration (same seed, same key sequence).
    """
    sigma_sq, tau = PAPER_SETTING
    run = Run("lipschitz", sigma_sq, tau, ("right",))
    config = config_for(run, seeds[0]).replace(tolerance=tolerance)
    planner = Planner(task, config, rollout=linear_rollout)
    state = jax.tree.map(
        lambda *leaves: jnp.stack(leaves), *(planner.init(seed=seed) for seed in seeds)
    )
    started = time.perf_counter()
    state, _ = jax.jit(jax.vmap(functools.partial(planner.optimize, num_iterations=iterations)))(
        state
    )
    ran = np.asarray(state.iteration).astype(int)
    seconds = time.perf_counter() - started
    stopped = np.asarray(state.theta)
    stopped_gap = batch_objective(qp, stopped) - f_star
    final_gap = full["gap"][:, -1]
    reference = full["means"][np.arange(len(seeds)), ran]
    mismatch = float(np.max(np.abs(stopped - reference)))
    converged = np.asarray(state.converged).astype(bool)
    return dict(
        tolerance=tolerance,
        curve=f"sigma^2 = {sigma_sq:g}, tau = {tau:g}, eta = 1/L",
        seeds=seeds,
        iterations_budget=iterations,
        converged=[bool(c) for c in converged],
        iterations_run=interval_record(ran),
        iterations_saved=interval_record(iterations - ran),
        gap_stopped_iterate=interval_record(stopped_gap),
        gap_full_iterate=interval_record(final_gap),
        gap_paid=interval_record(stopped_gap - final_gap),
        stopped_iterate_matches_full_run=dict(max_abs_difference=mismatch, agrees=mismatch < 1e-9),
        seconds=seconds,
    )


def finite_difference_job(
    qp, f_star: float, iterations: int, seed: int, step: float
) -> tuple[np.ndarray, float]:
    """One seed of the appendix's baseline from u = 0: Gaussian finite differences of the QP
    objective (the rollout cost, checked in ``verify_linear_rollout``), a step, CVXPY projection.
    Returns the gaps of u_0..u_K and the seconds per iteration. Runs in a worker process."""
    project = baselines.FeasibleSetProjection(qp)
    u0 = np.zeros((qp.horizon, qp.nu))
    gaps = np.empty(iterations + 1)
    gaps[0] = qp.objective(u0) - f_star

    def record(k, u):
        gaps[k + 1] = qp.objective(u) - f_star

    started = time.perf_counter()
    baselines.finite_difference_descent(
        lambda batch: batch_objective(qp, batch),
        project,
        u0,
        iterations=iterations,
        num_samples=NUM_SAMPLES,
        perturbation=FD_PERTURBATION,
        step=step,
        seed=seed,
        callback=record,
    )
    return gaps, (time.perf_counter() - started) / iterations


def run_finite_differences(
    qp, f_star: float, iterations: int, seeds: list[int], workers: int
) -> dict[float, dict]:
    """Every (step, seed) job of the baseline, in ``workers`` CPU processes (in this process
    when ``workers`` is 1). Returns per step the (S, K+1) gaps and the mean seconds per
    iteration."""
    jobs = [(step, seed) for step in FD_STEPS for seed in seeds]
    outputs = {}
    with tqdm(
        total=len(jobs),
        desc=f"finite differences + CVXPY projection ({len(jobs)} runs, {workers} processes)",
        unit="run",
    ) as bar:
        if workers <= 1:
            for step, seed in jobs:
                outputs[step, seed] = finite_difference_job(qp, f_star, iterations, seed, step)
                bar.update(1)
        else:
            # Workers compute on the CPU only (they must not claim the accelerator), one thread
            # each.
            saved = {
                k: os.environ.get(k)
                for k in ("JAX_PLATFORMS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")
            }
            os.environ.update(JAX_PLATFORMS="cpu", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
            try:
                context = multiprocessing.get_context("spawn")
                with concurrent.futures.ProcessPoolExecutor(
                    max_workers=workers, mp_context=context
                ) as pool:
                    futures = {
                        pool.submit(finite_difference_job, qp, f_star, iterations, seed, step): (
                            step,
                            seed,
                        )
                        for step, seed in jobs
                    }
                    for future in concurrent.futures.as_completed(futures):
                        outputs[futures[future]] = future.result()
                        bar.update(1)
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
    return {
        step: dict(
            gap=np.stack([outputs[step, seed][0] for seed in seeds]),
            seconds_per_iteration=float(np.mean([outputs[step, seed][1] for seed in seeds])),
        )
        for step in FD_STEPS
    }


def curve_indices(iterations: int) -> np.ndarray:
    """Log-spaced iteration indices 0..K for the JSON's subsampled curves."""
    spaced = np.round(np.logspace(0, np.log10(iterations), CURVE_POINTS)).astype(int)
    return np.unique(np.concatenate([[0], spaced]))


def checkpoints(iterations: int) -> list[int]:
    """The paper's 100, 1000 and 20,000 that fit, and the last iteration."""
    return sorted({c for c in CHECKPOINTS if c <= iterations} | {iterations})


def tail_median(gap: np.ndarray) -> float:
    """Median gap over the last ``TAIL_FRACTION`` of the iterations."""
    return float(np.median(gap[-max(1, int(TAIL_FRACTION * (len(gap) - 1))) :]))


def iterations_to(gap: np.ndarray, target: float) -> int | None:
    """First iteration with ``gap <= target``, or None if never."""
    hits = np.flatnonzero(gap <= target)
    return int(hits[0]) if hits.size else None


def compare(mine: float | None, theirs: float | None) -> str:
    """'beats', 'ties' or 'loses to' for a smaller-is-better number (None: never reached).

    Within ``TIE_BAND`` (relative) is a tie, so noise around one plateau does not decide.
    """
    if mine is None or theirs is None:
        return "ties" if mine == theirs else ("loses to" if mine is None else "beats")
    if mine < (1.0 - TIE_BAND) * theirs:
        return "beats"
    return "loses to" if mine > (1.0 + TIE_BAND) * theirs else "ties"


def summarise(curves: list[dict], fd_runs: list[dict]) -> None:
    """Add ``tail``, ``target`` and ``iterations_to_target`` to every curve, in place.

    All three are of the seed-mean iterate curve (``_gap``); ``iterations_to_target_per_seed``
    gives each seed's own first iteration at the same target (None: never).
    A setting's target is ``TARGET_FACTOR`` times the largest tail among its MPPI curves; the
    finite-difference runs get the target of the paper's setting, whose M-MPPI they face.
    """
    targets: dict[tuple[float, float], float] = {}
    for curve in curves:
        curve["tail"] = tail_median(curve["_gap"])
        key = (curve["sigma_sq"], curve["temperature"])
        targets[key] = max(targets.get(key, 0.0), TARGET_FACTOR * curve["tail"])
    for curve in curves:
        curve["target"] = targets[(curve["sigma_sq"], curve["temperature"])]
    for fd in fd_runs:
        fd["tail"] = tail_median(fd["_gap"])
        fd["target"] = targets[PAPER_SETTING]
    for entry in curves + fd_runs:
        entry["iterations_to_target"] = iterations_to(entry["_gap"], entry["target"])
        entry["iterations_to_target_per_seed"] = [
            iterations_to(g, entry["target"]) for g in entry["_gap_seeds"]
        ]


def public(entry: dict) -> dict:
    """A curve without its full-length arrays (keys starting with an underscore)."""
    return {k: v for k, v in entry.items() if not k.startswith("_")}


def steps_text(k: int | None) -> str:
    """An iteration count for the report, 'never' if the target was not reached."""
    return "never" if k is None else str(k)


def compare_intervals(
    mine: list[float], theirs: list[float], mine_mean: float, theirs_mean: float
) -> str:
    """'beats', 'ties' or 'loses to' for smaller-is-better 95 % intervals over seeds: decided
    only where the intervals do not overlap (with one seed, by ``compare`` on the values)."""
    if mine[0] == mine[1] and theirs[0] == theirs[1]:
        return compare(mine_mean, theirs_mean)
    if mine[1] < theirs[0]:
        return "beats"
    return "loses to" if mine[0] > theirs[1] else "ties"


def versus(mine: dict, theirs: dict, final: int) -> tuple[str, str, str]:
    """(speed outcome, final-gap outcome, the numbers behind both) of one curve against another.

    Speed: iterations for the seed-mean iterate gap to reach the target (relative tie band);
    final gap: the 95 % t-intervals over seeds of the iterate's gap at the last iteration."""
    speed = compare(mine["iterations_to_target"], theirs["iterations_to_target"])
    k = str(final)
    end = compare_intervals(
        mine["gap_at_ci95"][k], theirs["gap_at_ci95"][k], mine["gap_at"][k], theirs["gap_at"][k]
    )

    def interval(entry):
        low, high = entry["gap_at_ci95"][k]
        return f"{entry['gap_at'][k]:.3g} [{low:.3g}, {high:.3g}]"

    numbers = (
        f"{steps_text(mine['iterations_to_target'])} vs "
        f"{steps_text(theirs['iterations_to_target'])} iterations to "
        f"mean iterate gap <= {mine['target']:.2g}; iterate gap@{final} {interval(mine)} vs "
        f"{interval(theirs)}"
    )
    return speed, end, numbers


def verdicts(curves: list[dict], fd_runs: list[dict], final: int) -> dict[str, str]:
    """One sentence per panel, computed from the iterations-to-target and the final gaps.

    The paper's claim for the left and middle panels is about speed ("a larger step size leads
    to a faster convergence rate"), so the verdict there is on iterations to the target; for
    the right panel ("our method outperforms FD") both speed and final gap must favour M-MPPI.
    """
    by_key = {(c["policy"], c["sigma_sq"], c["temperature"]): c for c in curves}
    sentences = {}
    for panel, settings in SETTINGS.items():
        outcomes, parts = [], []
        for sigma_sq, tau in settings:
            inverse = by_key[("lipschitz", sigma_sq, tau)]
            speed, end, numbers = versus(inverse, by_key[("mppi", sigma_sq, tau)], final)
            outcomes.append(speed)
            parts.append(
                f"sigma^2 = {sigma_sq:g}, tau = {tau:g}, L_Sigma = {inverse['L_sigma']:.3g}, 1/L = "
                f"{inverse['eta']:.3g}: "
                f"{speed} in speed, {end} in final gap ({numbers})"
            )
        if all(o == "beats" for o in outcomes):
            verdict = "beats eta = 1 in every setting, as the paper claims"
        elif "beats" in outcomes and "loses to" not in outcomes:
            verdict = (
                f"beats eta = 1 in {outcomes.count('beats')} of {len(outcomes)} settings "
                "and ties in the rest"
            )
        elif "beats" not in outcomes and "loses to" not in outcomes:
            verdict = (
                "ties with eta = 1 in every setting, so the paper's claim is not borne out here"
            )
        else:
            verdict = (
                f"does not consistently beat eta = 1 (beats in {outcomes.count('beats')}, loses in "
                f"{outcomes.count('loses to')} of {len(outcomes)} settings)"
            )
        sentences[panel] = (
            f"{panel.capitalize()} panel: eta = 1/L {verdict}; speed is iterations to the target "
            f"({'; '.join(parts)})."
        )
    mmppi = next(c for c in curves if "right" in c["panels"])
    parts, holds = [], []
    for fd in fd_runs:
        speed, end, numbers = versus(mmppi, fd, final)
        holds.append(speed == end == "beats")
        against = {"beats": "beats it", "ties": "ties with it", "loses to": "loses to it"}
        parts.append(
            f"against FD at step {fd['step']:g} it {against[speed]} in speed and {against[end]} in "
            f"final gap ({numbers})"
        )
    if all(holds):
        verdict = "outperforms finite differences at every step tried, as the paper claims"
    elif any(holds):
        kept = ", ".join(f"{fd['step']:g}" for fd, ok in zip(fd_runs, holds) if ok)
        verdict = f"outperforms finite differences, as the paper claims, only at step {kept}"
    else:
        verdict = "does not outperform finite differences at any step tried"
    sentences["right"] = f"Right panel: M-MPPI (eta = 1/L) {verdict}: {'; '.join(parts)}."
    return sentences


def plot(
    path: Path, curves: list[dict], fd_runs: list[dict], iterations: int, record: dict
) -> None:
    """The three-panel figure: seed-mean iterate gap with its 95 % band, and the best sample
    seen."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    ks = np.arange(iterations + 1)
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    titles = {
        "left": f"tau = {LEFT_TEMPERATURE:g}, Sigma = sigma^2 I",
        "middle": f"Sigma = {MIDDLE_SIGMA_SQ:g} I",
        "right": f"M-MPPI vs finite differences (sigma^2 = {PAPER_SETTING[0]:g}, tau = "
        f"{PAPER_SETTING[1]:g})",
    }

    def positive(gap):
        # A log axis cannot show a gap <= 0 (a mean outside C can score below f*): left blank.
        return np.where(gap > 0, gap, np.nan)

    def draw(ax, entry, style, colour, label, lw=1.2):
        ax.plot(ks, positive(entry["_gap"]), style, color=colour, lw=lw, label=label)
        low, high = entry["_band"]
        floor = np.nanmin(positive(entry["_gap"])) * 1e-3 if np.any(entry["_gap"] > 0) else 1e-12
        ax.fill_between(
            ks, np.maximum(low, floor), np.maximum(high, floor), color=colour, alpha=0.15, lw=0
        )

    for ax, panel in zip(axes, ("left", "middle", "right")):
        for curve in curves:
            if panel not in curve["panels"]:
                continue
            if panel == "right":
                colour, label = (
                    colours[0],
                    f"M-MPPI iterate, eta = 1/L (L = {curve['L_sigma']:.3g})",
                )
            else:
                colour = colours[SETTINGS[panel].index((curve["sigma_sq"], curve["temperature"]))]
                varied = (
                    f"sigma^2 = {curve['sigma_sq']:g}"
                    if panel == "left"
                    else f"tau = {curve['temperature']:g}"
                )
                label = f"{varied}, {POLICY_LABEL[curve['policy']]} (L = {curve['L_sigma']:.3g})"
            draw(ax, curve, POLICY_STYLE[curve["policy"]], colour, label)
            ax.plot(ks, positive(curve["_best"]), BEST_STYLE, color=colour, lw=0.7, alpha=0.7)
        if panel == "right":
            for fd, colour in zip(fd_runs, colours[3:]):
                draw(ax, fd, "-", colour, f"FD + projection, step {fd['step']:g}", lw=1.0)
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Line2D([], [], ls=BEST_STYLE, color="grey", lw=0.7))
        labels.append("dashed: best sample seen (not the iterate)")
        ax.set_yscale("log")
        ax.set_xscale("symlog", linthresh=10)
        ax.set_xlim(0, iterations)
        ax.set_xlabel("iteration k")
        ax.set_title(titles[panel], fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(handles, labels, fontsize=7, loc="lower left")
    axes[0].set_ylabel(f"optimality gap f(mu_k) - f*, mean over {record['num_seeds']} seeds")
    machine = record["machine"]
    fig.suptitle(
        f"Constrained LQR (double integrator, T = 10, N = {NUM_SAMPLES}): gap of the ITERATE (mean "
        "mu_k), mean over "
        f"{record['num_seeds']} seeds with 95 % t-interval band; dash-dot eta = 1 (MPPI), solid "
        "eta = 1/L_Sigma, "
        "dotted adaptive (beyond the paper);\nthin dashed: best single sample seen so far (not the "
        "iterate). "
        f"Linear JAX rollout, checked against MJX; float64; run on {machine['device']} "
        f"({machine['backend']}).",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def markdown(
    curves: list[dict], fd_runs: list[dict], marks: list[int], sentences: dict, record: dict
) -> str:
    """The results snippet: gaps with intervals, the stopping rule, L_Sigma against L_hat,
    verdicts."""
    final = str(marks[-1])
    seeds = record["num_seeds"]
    machine = record["machine"]
    columns = [
        "panel",
        "curve",
        "L_Sigma",
        "eta",
        *(f"iterate gap@{k}" for k in marks),
        f"best sample gap@{final}",
        "tail median",
        "target",
        "iterations to target",
    ]
    lines = [
        "# LQR figure: optimality gap of the iterate (the mean), over seeds",
        "",
        f"Generated by `scripts/reproduce_lqr.py --seeds {seeds}` ({record['iterations']} "
        f"iterations, N = {NUM_SAMPLES} "
        f"antithetic samples, seeds {record['seeds'][0]}..{record['seeds'][-1]}, "
        f"{record['dtype']}; "
        f"{record['runtime_s']['total']:.0f} s on {machine['device']} ({machine['backend']} "
        "backend; host CPU "
        f"{machine['cpu']}, {machine['cpu_cores']} cores; finite differences in "
        f"{record['fd_workers']} CPU processes), "
        f"{machine['date']}). f* = {record['f_star']:.10g} (CVXPY), f(0) - f* = "
        f"{record['f_initial'] - record['f_star']:.4g}, "
        f"lambda_max(Q) = {record['lambda_max_Q']:.5g}. Rollouts: a pure-JAX linear model of the "
        "double integrator, not "
        "MJX, checked against the MJX rollout (max relative cost error "
        f"{record['verification']['max_relative_cost_error']:.1e}, max mean difference after "
        f"{record['verification']['planner_iterations']} planner iterations "
        f"{record['verification']['max_mean_error']:.1e}).",
        "",
        f"Every number is over the {seeds} seeds: `mean [95 % t-interval]` (mean +- "
        f"t_0.975,{seeds - 1} s / sqrt({seeds})). "
        '"Iterate gap" is f(mu_k) - f* of the MPPI mean mu_k, the iterate the paper studies (the '
        "library's default "
        '`plan_choice="mean"`); "best sample gap" is the best single feasible sample seen in '
        "iterations 0..k-1, which "
        'is NOT the iterate (only `plan_choice="best"` would apply it). The mean stayed in C on '
        f"{record['mean_feasible_fraction']:.1%} of (iteration, seed) pairs over all curves. The "
        "curves level off at a "
        "tail set by Sigma and tau, not by eta: the iteration converges to a stationary point of "
        "the free energy F "
        "(Theorem 1), not to u*. Speed is the iterations for the seed-mean iterate gap to reach "
        "the target, "
        f"{TARGET_FACTOR:g}x the largest tail median (median over the last {TAIL_FRACTION:.0%} of "
        "iterations) among the "
        "setting's curves; final gaps are compared by their intervals (overlap = tie). The "
        "adaptive step is beyond the paper.",
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
    ]

    def gap_cell(entry, k, key="gap_at"):
        low, high = entry[f"{key}_ci95"][k]
        return f"{entry[key][k]:.3g} [{low:.3g}, {high:.3g}]"

    for panel in ("left", "middle", "right"):
        for curve in curves:
            if panel in curve["panels"]:
                eta = "adaptive" if curve["policy"] == "adaptive" else f"{curve['eta']:.4g}"
                cells = [panel, curve["label"], f"{curve['L_sigma']:.4g}", eta]
                cells += [gap_cell(curve, str(k)) for k in marks]
                cells += [gap_cell(curve, final, "best_sample_gap_at")]
                cells += [
                    f"{curve['tail']:.3g}",
                    f"{curve['target']:.2g}",
                    steps_text(curve["iterations_to_target"]),
                ]
                lines.append("| " + " | ".join(cells) + " |")
    for fd in fd_runs:
        cells = [
            "right",
            fd["label"],
            "-",
            f"{fd['step']:g} (step)",
            *(gap_cell(fd, str(k)) for k in marks),
            "-",
        ]
        cells += [
            f"{fd['tail']:.3g}",
            f"{fd['target']:.2g}",
            steps_text(fd["iterations_to_target"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")

    stop = record["stopping_rule"]
    lines += [
        "",
        "## The stopping rule",
        "",
        f"`Settings().replace(tolerance={stop['tolerance']:g})` on {stop['curve']} (the paper's "
        f"setting), {seeds} seeds, "
        f"budget K = {stop['iterations_budget']}. Rule, fixed before the results: the smallest "
        "round value (1, 2 or 5 x 10^n) "
        "at or above the largest per-seed median of ||grad F_hat||_P over the last "
        f"{TAIL_FRACTION:.0%} of the full run "
        f"(per-seed tail medians {min(stop['grad_norm_tail_median_per_seed']):.3g} to "
        f"{max(stop['grad_norm_tail_median_per_seed']):.3g}). The K-loop stopped early in "
        f"{sum(stop['converged'])} of {seeds} seeds.",
        "",
        "| quantity (over seeds) | mean [95 % t-interval] |",
        "|---|---|",
        f"| iterations run | {interval_text(stop['iterations_run'], '.4g')} |",
        f"| iterations saved (of {stop['iterations_budget']}) | "
        f"{interval_text(stop['iterations_saved'], '.4g')} |",
        f"| iterate gap when stopped | {interval_text(stop['gap_stopped_iterate'])} |",
        f"| iterate gap after all {stop['iterations_budget']} | "
        f"{interval_text(stop['gap_full_iterate'])} |",
        f"| gap paid (stopped minus full) | {interval_text(stop['gap_paid'])} |",
        "",
        "The stopped iterate equals the full run's iterate at the same iteration (same seeds; max "
        "difference "
        f"{stop['stopped_iterate_matches_full_run']['max_abs_difference']:.1e}).",
        "",
        "## L_Sigma against the local constrained estimate",
        "",
        "The closed form L_Sigma = 1 - tau / (tau + sigma^2 lambda_max(Q)) is exact for the "
        "unconstrained quadratic; it "
        "ignores the feasible set C. `Planner.local_lipschitz` estimates L_hat = ||I - Sigma^-1/2 "
        "Cov_rho Sigma^-1/2|| "
        "at an iterate from the feasible samples' tilted covariance (one fresh batch of N "
        "samples). Below, L_hat at each "
        f"constant-step curve's final iterate (after {record['iterations']} iterations), over the "
        f"{seeds} seeds, and "
        "whether the step meets Theorem 2's condition eta < 2 / L judged with the local L_hat. "
        "L_hat is a sampled "
        "estimate at one iterate, while Theorem 2 needs a bound over the iterates: eta >= 2 / "
        "L_hat means the theorem's "
        "guarantee does not cover that step there; eta < 2 / L_hat is necessary for it, not "
        "sufficient.",
        "",
        "| curve | L_Sigma (closed form) | L_hat at final iterate | eta | 2 / L_hat | seeds with "
        "eta >= 2 / L_hat |",
        "|---|---|---|---|---|---|",
    ]
    for curve in curves:
        if curve["policy"] == "adaptive":
            continue
        local = curve["local_lipschitz_final"]
        lines.append(
            f"| {curve['label']} | {curve['L_sigma']:.4g} | {interval_text(local, '.4g')} | "
            f"{curve['eta']:.4g} | "
            f"{2.0 / local['mean']:.4g} | {curve['theorem2_local_violations']} of {seeds} |"
        )
    lines += ["", "## Verdicts", "", *(sentences[p] for p in ("left", "middle", "right")), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:  # noqa: PLR0915 - the experiment, in order
    """Run the experiment, write the PNG, JSON and markdown, and return the JSON record."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--iterations", type=int, default=20000, help="updates per curve (default 20000)"
    )
    parser.add_argument(
        "--quick", action="store_true", help="50 iterations: a smoke test of the whole pipeline"
    )
    parser.add_argument(
        "--out", type=Path, default=REPO / "docs", help="output folder (default docs/)"
    )
    parser.add_argument(
        "--results",
        type=Path,
        default=None,
        help="folder of the JSON (default: benchmarks/results/, or --out when --out is given)",
    )
    parser.add_argument("--seed", type=int, default=0, help="first PRNG seed (default 0)")
    parser.add_argument(
        "--seeds",
        type=int,
        default=10,
        help="number of seeds, seed .. seed + seeds - 1 (default 10)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="CPU processes for the finite-difference runs "
        "(default: the CPU count, 1 with --quick)",
    )
    args = parser.parse_args(argv)
    iterations = 50 if args.quick else args.iterations
    if iterations < 1:
        parser.error(f"--iterations must be >= 1, got {iterations}")
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    seeds = list(range(args.seed, args.seed + args.seeds))
    jobs = len(FD_STEPS) * len(seeds)
    workers = (
        args.workers if args.workers is not None else (1 if args.quick else os.cpu_count() or 1)
    )
    workers = max(1, min(workers, jobs))
    jax.config.update("jax_enable_x64", True)
    if args.results is None:
        args.results = REPO / "benchmarks" / "results" if args.out == REPO / "docs" else args.out
    args.out.mkdir(parents=True, exist_ok=True)
    args.results.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    task = load_task("double_integrator")
    qp = baselines.lqr_qp(task)
    _, f_star = baselines.solve_qp(qp)
    linear_rollout = make_linear_rollout(task, qp)
    verification = verify_linear_rollout(task, qp, linear_rollout, seed=args.seed)
    print(f"linear rollout agrees with MJX: {verification}")
    setup_s = time.perf_counter() - started
    lambda_max = float(np.linalg.eigvalsh(qp.Q)[-1])

    runs = make_runs()
    mppi_started = time.perf_counter()
    results = run_mppi(task, runs, linear_rollout, iterations, seeds, qp, f_star)
    mppi_s = time.perf_counter() - mppi_started
    stop_started = time.perf_counter()
    paper_run = next(
        run
        for run in runs
        if (run.policy, run.sigma_sq, run.temperature) == ("lipschitz", *PAPER_SETTING)
    )
    tolerance, grad_tails = tolerance_rule(results[paper_run]["grad_norm"])
    stopping = run_stopping_rule(
        task, linear_rollout, iterations, seeds, tolerance, results[paper_run], qp, f_star
    )
    stopping["grad_norm_tail_median_per_seed"] = grad_tails
    stopping["rule"] = (
        "smallest 1/2/5 x 10^n >= the largest over seeds of the median ||grad F_hat||_P over the "
        "last "
        f"{TAIL_FRACTION:.0%} of the full eta = 1/L run at sigma^2 = {PAPER_SETTING[0]:g}, tau = "
        f"{PAPER_SETTING[1]:g}"
    )
    stop_s = time.perf_counter() - stop_started
    print(
        f"stopping rule: tolerance {tolerance:g}, iterations saved "
        f"{interval_text(stopping['iterations_saved'], '.4g')}, "
        f"gap paid {interval_text(stopping['gap_paid'])}"
    )
    fd_started = time.perf_counter()
    fd_results = run_finite_differences(qp, f_star, iterations, seeds, workers)
    fd_s = time.perf_counter() - fd_started

    marks = checkpoints(iterations)
    points = curve_indices(iterations)

    def over_seeds(entry: dict, gaps: np.ndarray, prefix: str = "") -> None:
        mean, low, high = t_interval(gaps)
        entry[f"{prefix}gap_at"] = {str(k): float(mean[k]) for k in marks}
        entry[f"{prefix}gap_at_ci95"] = {str(k): [float(low[k]), float(high[k])] for k in marks}

    curves = []
    for run in runs:
        result = results[run]
        steps = result["step_size"]
        mean, low, high = t_interval(result["gap"])
        best_mean, best_low, best_high = t_interval(result["best_gap"][:, 1:])
        best_mean = np.concatenate([[np.nan], best_mean])
        eta = None if run.policy == "adaptive" else float(steps[0, 0])
        local = result["local_lipschitz"]
        curve = dict(
            label=f"sigma^2 = {run.sigma_sq:g}, tau = {run.temperature:g}, "
            f"{POLICY_LABEL[run.policy]}",
            policy=run.policy,
            panels=list(run.panels),
            sigma_sq=run.sigma_sq,
            temperature=run.temperature,
            eta=eta,
            L_sigma=float(
                lipschitz_constant(qp.Q, np.full(task.num_decisions, run.sigma_sq), run.temperature)
            ),
            L_sigma_planner=result["planner_lipschitz"],
            local_lipschitz_final=interval_record(local),
            theorem2_local_violations=None if eta is None else int(np.sum(eta >= 2.0 / local)),
            step_size_quantiles=dict(
                zip(("min", "median", "max"), map(float, np.quantile(steps, [0.0, 0.5, 1.0])))
            )
            if run.policy == "adaptive"
            else None,
            mean_feasible_at={str(k): float(result["feasible"][:, k].mean()) for k in marks},
            mean_feasible_fraction=float(result["feasible"].mean()),
            grad_norm_final=interval_record(result["grad_norm"][:, -1]),
            curve=dict(
                iteration=points.tolist(),
                gap=mean[points].tolist(),
                gap_ci95_low=low[points].tolist(),
                gap_ci95_high=high[points].tolist(),
                best_sample_gap=[
                    None if not np.isfinite(v) else float(v) for v in best_mean[points]
                ],
                mean_feasible_fraction=result["feasible"][:, points].mean(axis=0).tolist(),
            ),
            _gap=mean,
            _gap_seeds=result["gap"],
            _band=(low, high),
            _best=best_mean,
        )
        over_seeds(curve, result["gap"])
        best = result["best_gap"].copy()
        best[:, 0] = (
            best[:, 1] if best.shape[1] > 1 else np.nan
        )  # k = 0 has no sample yet; shown from k = 1
        over_seeds(curve, best, "best_sample_")
        curves.append(curve)
    fd_runs = []
    for step in FD_STEPS:
        gaps = fd_results[step]["gap"]
        mean, low, high = t_interval(gaps)
        fd = dict(
            label=f"finite differences + projection, step {step:g}",
            perturbation=FD_PERTURBATION,
            step=step,
            step_times_lambda_max=step * lambda_max,
            stable=step * lambda_max < 2.0,
            num_samples=NUM_SAMPLES,
            projection="CVXPY (Clarabel) Euclidean projection onto C every iteration",
            seconds_per_iteration=fd_results[step]["seconds_per_iteration"],
            curve=dict(
                iteration=points.tolist(),
                gap=mean[points].tolist(),
                gap_ci95_low=low[points].tolist(),
                gap_ci95_high=high[points].tolist(),
            ),
            _gap=mean,
            _gap_seeds=gaps,
            _band=(low, high),
        )
        over_seeds(fd, gaps)
        fd_runs.append(fd)
    summarise(curves, fd_runs)
    sentences = verdicts(curves, fd_runs, marks[-1])

    record = dict(
        description="Paper's LQR figure over seeds: optimality gap f(mu_k) - f* of the MPPI "
        "iterate (the mean; fig:LQR), mean and 95 % t-interval over seeds, with the best sample "
        "seen (not the iterate) beside it",
        statistics=f"mean over seeds and two-sided {CONFIDENCE:.0%} Student-t interval of the mean "
        "(t_0.975,S-1 s / sqrt(S))",
        rollout="pure-JAX linear model x = M u + F x0 of the double integrator "
        "(scripts/lqr_linear_rollout.py), "
        "not MJX; verified against the MJX rollout",
        verification=verification,
        task="double_integrator",
        iterations=iterations,
        num_samples=NUM_SAMPLES,
        antithetic=True,
        seed=args.seed,
        seeds=seeds,
        num_seeds=len(seeds),
        plan_choice="mean (gap_at: the iterate); best_sample_gap_at: best feasible sample seen, "
        "not the iterate",
        dtype="float64",
        f_star=f_star,
        f_initial=qp.objective(np.zeros(task.num_decisions)),
        lambda_max_Q=lambda_max,
        adaptive_step_bounds=[MPPI.adaptive_min_step, MPPI.adaptive_max_step],
        speed_measure=dict(
            target_factor=TARGET_FACTOR,
            tail_fraction=TAIL_FRACTION,
            tie_band=TIE_BAND,
            curve="seed-mean iterate gap",
        ),
        checkpoints=marks,
        mean_feasible_fraction=float(np.mean([results[run]["feasible"].mean() for run in runs])),
        curves=[public(c) for c in curves],
        finite_differences=[public(fd) for fd in fd_runs],
        stopping_rule=stopping,
        verdicts=sentences,
        fd_workers=workers,
        machine=machine_info(),
    )
    plot(args.out / "lqr_figure.png", curves, fd_runs, iterations, record)
    record["runtime_s"] = dict(
        setup=setup_s,
        mppi=mppi_s,
        stopping_rule=stop_s,
        finite_differences=fd_s,
        total=time.perf_counter() - started,
    )
    (args.out / "lqr_results.md").write_text(markdown(curves, fd_runs, marks, sentences, record))
    (args.results / "lqr_figure.json").write_text(json.dumps(record, indent=1))
    for panel in ("left", "middle", "right"):
        print(sentences[panel])
    print(
        f"wrote lqr_figure.png, lqr_results.md to {args.out}, lqr_figure.json to {args.results} in "
        f"{record['runtime_s']['total']:.1f} s"
    )
    return record


if __name__ == "__main__":
    main(sys.argv[1:])
