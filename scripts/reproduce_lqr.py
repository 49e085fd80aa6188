"""Reproduce the paper's LQR figure (section 6.1, fig:LQR): optimality gap of MPPI's mean.

Three panels on the constrained double-integrator LQR (``load_task("double_integrator")``,
cost ``J = sum_t ||x_t||^2 + ||u_t||^2``), N = 1000 antithetic samples, mean initialised at
zero, ``--iterations`` updates (20,000 as in the appendix):

- left: tau = 1 and two sampling variances Sigma = sigma^2 I with very different L_Sigma;
- middle: Sigma = 1e-4 I and two temperatures;
- right: multi-step MPPI (eta = 1/L_Sigma, Sigma = 1e-4 I, tau = 1) against the appendix's
  finite-difference baseline (perturbation std 1e-3, N = 1000, projection onto C) from u = 0.

In the left and middle panels each setting is run with the paper's two step sizes, eta = 1
(classical MPPI, dashed) and eta = 1/L_Sigma (solid), plus this project's adaptive step
(dotted, beyond the paper). L_Sigma is the appendix's closed form
``1 - tau / (tau + sigma^2 lambda_max(Q))`` with Q the Hessian of J. The gap is
``f(mu_k) - f*``: the QP objective of the mean, f* the CVXPY optimum; the mean itself may leave
C when eta > 1, so its feasibility is recorded beside every gap.

Finite differences: the appendix's step 1e-3 is just above the stability limit
``2 / lambda_max(Q) = 9.8e-4`` of gradient descent on J, so that run oscillates along the
stiffest direction, held in C only by the projection. The appendix writes the LQR objective
with a factor 1/2 (``1/2 x'Qx + 1/2 u'Ru``), on which a step of 1e-3 is a step of 5e-4 on J;
that stable run is shown too. Both project with CVXPY (``FeasibleSetProjection``) every
iteration, about 1.5 ms each, so they run all iterations.

Rollouts: NOT MJX. The MJX rollout costs about 16 ms per iteration here, so 20,000 iterations
on nine curves would take most of an hour; the planner instead runs on a pure-JAX linear model
of the same dynamics (``scripts/lqr_linear_rollout.py``: ``x = M u + F x0`` from the QP that
``lqr_qp`` measures from MJX, with the library's cost and feasibility rules). The script
first checks that model against the MJX rollout (costs and feasibility on random controls, and
20 planner iterations giving the same means) and records the check in the JSON.

Precision: float64 (``jax_enable_x64``, set here and not by the library), so that small gaps
are not float32 rounding.

Outputs (``--out``, default docs/): lqr_figure.png, lqr_figure.json, lqr_results.md. The
verdicts in lqr_results.md are computed from the numbers (see ``verdicts``). The full run
takes about 4.5 minutes on two CPU cores (measured: 263 s); ``--quick`` (50 iterations) 40 s.
Usage: ``python scripts/reproduce_lqr.py [--iterations 20000] [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from lqr_linear_rollout import make_linear_rollout
from benchmarks.machine import machine_info
from mjx_mppi import baselines
from mjx_mppi import Planner, PlannerConfig
from mjx_mppi.step_size import lipschitz_constant
from mjx_mppi import load_task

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
POLICY_STYLE = {"mppi": "--", "lipschitz": "-", "adaptive": ":"}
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


def config_for(run: Run, seed: int) -> PlannerConfig:
    """The planner configuration of one curve (the paper's N = 1000 antithetic samples)."""
    return PlannerConfig(
        num_samples=NUM_SAMPLES,
        temperature=run.temperature,
        sigma=float(np.sqrt(run.sigma_sq)),
        step_size=run.policy,
        antithetic=True,
        seed=seed,
    )


def verify_linear_rollout(task, qp, linear_rollout, *, seed: int) -> dict:
    """Check the linear model against MJX; raise ``RuntimeError`` if they disagree.

    Costs and violation bits are compared where the controls are inside their bounds: outside,
    MuJoCo clamps ctrl to ctrlrange while the linear model does not, and both reject the sample
    anyway. Then ``VERIFY_ITERATIONS`` planner updates from the same seed must give the same means.
    """
    from mjx_mppi import make_rollout
    from mjx_mppi.rollout import CONTROL_BOUND

    rng = np.random.default_rng(seed)
    # Spreads chosen so that about half the sequences are feasible and every violation kind occurs.
    shape = (task.horizon, task.nu)
    controls = np.concatenate([rng.normal(0.0, 0.3, (192, *shape)), rng.normal(0.0, 0.8, (64, *shape))])
    mjx_out = make_rollout(task)(controls)
    start = (jnp.asarray(task.qpos0), jnp.asarray(task.qvel0))
    lin_out = jax.jit(linear_rollout)(jnp.asarray(controls), *start)
    in_bounds = ~((controls < task.ctrl_lower) | (controls > task.ctrl_upper)).any(axis=(1, 2))
    mjx_cost, lin_cost = np.asarray(mjx_out.cost)[in_bounds], np.asarray(lin_out.cost)[in_bounds]
    cost_error = float(np.max(np.abs(mjx_cost - lin_cost) / np.abs(mjx_cost)))
    mjx_violation, lin_violation = np.asarray(mjx_out.violation), np.asarray(lin_out.violation)
    feasible_agree = bool(np.array_equal(np.asarray(mjx_out.feasible), np.asarray(lin_out.feasible)))
    violation_agree = bool(
        np.array_equal(mjx_violation[in_bounds], lin_violation[in_bounds])
        and np.array_equal(mjx_violation & CONTROL_BOUND, lin_violation & CONTROL_BOUND)
    )

    sigma_sq, tau = PAPER_SETTING
    eta = 1.0 / float(lipschitz_constant(qp.Q, np.full(task.num_decisions, sigma_sq), tau))
    config = PlannerConfig(
        num_samples=NUM_SAMPLES, temperature=tau, sigma=float(np.sqrt(sigma_sq)), step_size="fixed", eta=eta, seed=seed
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
        feasibility_agrees=feasible_agree,
        violation_bits_agree=violation_agree,
        planner_iterations=VERIFY_ITERATIONS,
        planner_eta=eta,
        max_mean_error=mean_error,
    )
    if not (cost_error < 1e-9 and feasible_agree and violation_agree and mean_error < 1e-9):
        raise RuntimeError(f"the linear rollout disagrees with MJX: {report}")
    return report


def run_mppi(task, runs: list[Run], linear_rollout, iterations: int, seed: int, gap) -> dict[Run, dict]:
    """Run every curve, vmapped over runs that share a compiled program.

    A planner closes over the policy only to choose between a constant step (in the state) and
    the adaptive one, so the ``mppi`` and ``lipschitz`` runs share one program and the
    ``adaptive`` runs another. Each run's state comes from its own ``Planner``, so eta = 1/L
    is the library's ``lipschitz`` policy (finite-difference Hessian of the rollout).
    Returns, per run, the gap of mu_0..mu_K, the mean's feasibility, the step sizes used and
    the planner's L_Sigma.
    """
    planners = {run: Planner(task, config_for(run, seed), rollout=linear_rollout) for run in runs}
    states = {run: planners[run].init() for run in runs}
    results = {}
    for adaptive in (False, True):
        group = [run for run in runs if (run.policy == "adaptive") == adaptive]
        program = planners[group[0]]
        state = jax.tree.map(lambda *leaves: jnp.stack(leaves), *(states[run] for run in group))
        # One compiled program per chunk length (at most two: CHUNK and the remainder).
        compiled = {}
        means, feasible, steps = [], [], []
        label = "adaptive step" if adaptive else "eta = 1 and 1/L"
        with tqdm(total=iterations, desc=f"MPPI, {label} ({len(group)} curves)", unit="it") as bar:
            done = 0
            while done < iterations:
                count = min(CHUNK, iterations - done)
                if count not in compiled:
                    compiled[count] = jax.jit(jax.vmap(functools.partial(program.optimize, num_iterations=count)))
                state, info = compiled[count](state)
                means.append(np.asarray(info.mean))
                feasible.append(np.asarray(info.mean_feasible))
                steps.append(np.asarray(info.step_size))
                done += count
                bar.update(count)
        final = np.asarray(state.theta)
        final_out = jax.vmap(program.rollout, in_axes=(0, None, None))(final[:, None], state.qpos0[0], state.qvel0[0])
        means = np.concatenate([*means, final[:, None]], axis=1)
        feasible = np.concatenate([*feasible, np.asarray(final_out.feasible)], axis=1)
        steps = np.concatenate(steps, axis=1)
        for i, run in enumerate(group):
            results[run] = dict(
                gap=np.array([gap(u) for u in means[i]]),
                feasible=feasible[i].astype(bool),
                step_size=steps[i],
                planner_lipschitz=planners[run].lipschitz,
            )
    return results


def run_finite_differences(task, qp, linear_rollout, iterations: int, seed: int, step: float, gap) -> dict:
    """The appendix's baseline from u = 0: Gaussian finite differences, a step, CVXPY projection."""
    project = baselines.FeasibleSetProjection(qp)
    rollout = jax.jit(linear_rollout)
    start = (jnp.asarray(task.qpos0), jnp.asarray(task.qvel0))
    u0 = np.zeros((task.horizon, task.nu))
    gaps = np.empty(iterations + 1)
    gaps[0] = gap(u0)
    with tqdm(total=iterations, desc=f"finite differences, step {step:g}, CVXPY projection", unit="it") as bar:

        def record(k, u):
            gaps[k + 1] = gap(u)
            bar.update(1)

        started = time.perf_counter()
        baselines.finite_difference_descent(
            lambda batch: np.asarray(rollout(jnp.asarray(batch), *start).cost),
            project,
            u0,
            iterations=iterations,
            num_samples=NUM_SAMPLES,
            perturbation=FD_PERTURBATION,
            step=step,
            seed=seed,
            callback=record,
        )
        seconds = time.perf_counter() - started
    return dict(gap=gaps, seconds_per_iteration=seconds / iterations)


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


def public(entry: dict) -> dict:
    """A curve without its full-length arrays (keys starting with an underscore)."""
    return {k: v for k, v in entry.items() if not k.startswith("_")}


def steps_text(k: int | None) -> str:
    """An iteration count for the report, 'never' if the target was not reached."""
    return "never" if k is None else str(k)


def versus(mine: dict, theirs: dict, final: int) -> tuple[str, str, str]:
    """(speed outcome, final-gap outcome, the numbers behind both) of one curve against another."""
    speed = compare(mine["iterations_to_target"], theirs["iterations_to_target"])
    end = compare(mine["gap_at"][str(final)], theirs["gap_at"][str(final)])
    numbers = (
        f"{steps_text(mine['iterations_to_target'])} vs {steps_text(theirs['iterations_to_target'])} iterations to "
        f"gap <= {mine['target']:.2g}; gap@{final} {mine['gap_at'][str(final)]:.3g} vs {theirs['gap_at'][str(final)]:.3g}"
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
                f"sigma^2 = {sigma_sq:g}, tau = {tau:g}, L_Sigma = {inverse['L_sigma']:.3g}, 1/L = {inverse['eta']:.3g}: "
                f"{speed} in speed, {end} in final gap ({numbers})"
            )
        if all(o == "beats" for o in outcomes):
            verdict = "beats eta = 1 in every setting, as the paper claims"
        elif "beats" in outcomes and "loses to" not in outcomes:
            verdict = f"beats eta = 1 in {outcomes.count('beats')} of {len(outcomes)} settings and ties in the rest"
        elif "beats" not in outcomes and "loses to" not in outcomes:
            verdict = "ties with eta = 1 in every setting, so the paper's claim is not borne out here"
        else:
            verdict = (
                f"does not consistently beat eta = 1 (beats in {outcomes.count('beats')}, loses in "
                f"{outcomes.count('loses to')} of {len(outcomes)} settings)"
            )
        sentences[panel] = f"{panel.capitalize()} panel: eta = 1/L {verdict}; speed is iterations to the target ({'; '.join(parts)})."
    mmppi = next(c for c in curves if "right" in c["panels"])
    parts, holds = [], []
    for fd in fd_runs:
        speed, end, numbers = versus(mmppi, fd, final)
        holds.append(speed == end == "beats")
        against = {"beats": "beats it", "ties": "ties with it", "loses to": "loses to it"}
        parts.append(f"against FD at step {fd['step']:g} it {against[speed]} in speed and {against[end]} in final gap ({numbers})")
    if all(holds):
        verdict = "outperforms finite differences at every step tried, as the paper claims"
    elif any(holds):
        kept = ", ".join(f"{fd['step']:g}" for fd, ok in zip(fd_runs, holds) if ok)
        verdict = f"outperforms finite differences, as the paper claims, only at step {kept}"
    else:
        verdict = "does not outperform finite differences at any step tried"
    sentences["right"] = f"Right panel: M-MPPI (eta = 1/L) {verdict}: {'; '.join(parts)}."
    return sentences


def plot(path: Path, curves: list[dict], fd_runs: list[dict], iterations: int) -> None:
    """The three-panel figure: gap of the mean on a log scale against the iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = np.arange(iterations + 1)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    titles = {
        "left": f"tau = {LEFT_TEMPERATURE:g}, Sigma = sigma^2 I",
        "middle": f"Sigma = {MIDDLE_SIGMA_SQ:g} I",
        "right": f"M-MPPI vs finite differences (sigma^2 = {PAPER_SETTING[0]:g}, tau = {PAPER_SETTING[1]:g})",
    }
    
    def positive(gap):
        # A mean outside C can score below f*; a log axis cannot show it, so it is left blank.
        return np.where(gap > 0, gap, np.nan)

    for ax, panel in zip(axes, ("left", "middle", "right")):
        for curve in curves:
            if panel not in curve["panels"]:
                continue
            if panel == "right":
                colour, label = colours[0], f"M-MPPI, eta = 1/L (L = {curve['L_sigma']:.3g})"
            else:
                colour = colours[SETTINGS[panel].index((curve["sigma_sq"], curve["temperature"]))]
                varied = f"sigma^2 = {curve['sigma_sq']:g}" if panel == "left" else f"tau = {curve['temperature']:g}"
                label = f"{varied}, {POLICY_LABEL[curve['policy']]} (L = {curve['L_sigma']:.3g})"
            ax.plot(ks, positive(curve["_gap"]), POLICY_STYLE[curve["policy"]], color=colour, lw=1.2, label=label)
        if panel == "right":
            for fd, colour in zip(fd_runs, colours[3:]):
                ax.plot(ks, positive(fd["_gap"]), "-", color=colour, lw=1.0, alpha=0.85, label=f"FD + projection, step {fd['step']:g}")
        ax.set_yscale("log")
        ax.set_xscale("symlog", linthresh=10)
        ax.set_xlim(0, iterations)
        ax.set_xlabel("iteration k")
        ax.set_title(titles[panel], fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=7.5, loc="lower left")
    axes[0].set_ylabel("optimality gap f(mu_k) - f*")
    fig.suptitle(
        f"Constrained LQR (double integrator, T = 10, N = {NUM_SAMPLES}): gap of the mean; dashed eta = 1 (MPPI), "
        "solid eta = 1/L_Sigma, dotted adaptive (beyond the paper). Linear JAX rollout, checked against MJX.",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def markdown(curves: list[dict], fd_runs: list[dict], marks: list[int], sentences: dict, record: dict) -> str:
    """The results snippet: a table of gaps and one verdict per panel."""
    columns = ["panel", "curve", "L_Sigma", "eta", *(f"gap@{k}" for k in marks), "tail median", "target", "iterations to target"]
    lines = [
        "# LQR figure: optimality gap of the mean",
        "",
        f"Generated by `scripts/reproduce_lqr.py` ({record['iterations']} iterations, N = {NUM_SAMPLES} antithetic "
        f"samples, seed {record['seed']}, {record['dtype']}; {record['runtime_s']['total']:.0f} s on "
        f"{record['machine']['cpu']}, {record['machine']['cpu_cores']} cores). f* = {record['f_star']:.10g} (CVXPY), "
        f"f(0) - f* = {record['f_initial'] - record['f_star']:.4g}, lambda_max(Q) = {record['lambda_max_Q']:.5g}. "
        "Rollouts: a pure-JAX linear model of the double integrator, not MJX, checked against the MJX rollout "
        f"(max relative cost error {record['verification']['max_relative_cost_error']:.1e}, max mean difference after "
        f"{record['verification']['planner_iterations']} planner iterations {record['verification']['max_mean_error']:.1e}).",
        "",
        "Gaps are single-seed values of f(mu_k) - f* (the mean stayed in C on "
        f"{record['mean_feasible_fraction']:.1%} of iterations over all curves). The curves level off at a tail "
        "set by Sigma and tau, not by eta: the iteration converges to a stationary point of the free energy F "
        f"(Theorem 1), not to u*. So speed is compared as the iterations to reach the target, {TARGET_FACTOR:g}x the "
        "largest tail median (median gap over the last "
        f"{TAIL_FRACTION:.0%} of iterations) among the setting's curves. The adaptive step is beyond the paper.",
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
    ]
    for panel in ("left", "middle", "right"):
        for curve in curves:
            if panel in curve["panels"]:
                eta = "adaptive" if curve["policy"] == "adaptive" else f"{curve['eta']:.4g}"
                cells = [panel, curve["label"], f"{curve['L_sigma']:.4g}", eta]
                cells += [f"{curve['gap_at'][str(k)]:.3e}" for k in marks]
                cells += [f"{curve['tail']:.3e}", f"{curve['target']:.2e}", steps_text(curve["iterations_to_target"])]
                lines.append("| " + " | ".join(cells) + " |")
    for fd in fd_runs:
        cells = ["right", fd["label"], "-", f"{fd['step']:g} (step)", *(f"{fd['gap_at'][str(k)]:.3e}" for k in marks)]
        cells += [f"{fd['tail']:.3e}", f"{fd['target']:.2e}", steps_text(fd["iterations_to_target"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", *(sentences[p] for p in ("left", "middle", "right")), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    """Run the experiment, write the PNG, JSON and markdown, and return the JSON record."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=20000, help="updates per curve (default 20000)")
    parser.add_argument("--quick", action="store_true", help="50 iterations: a smoke test of the whole pipeline")
    parser.add_argument("--out", type=Path, default=REPO / "docs", help="output folder (default docs/)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed shared by every curve (default 0)")
    args = parser.parse_args(argv)
    iterations = 50 if args.quick else args.iterations
    if iterations < 1:
        parser.error(f"--iterations must be >= 1, got {iterations}")
    jax.config.update("jax_enable_x64", True)
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    task = load_task("double_integrator")
    qp = baselines.lqr_qp(task)
    _, f_star = baselines.solve_qp(qp)
    linear_rollout = make_linear_rollout(task, qp)
    verification = verify_linear_rollout(task, qp, linear_rollout, seed=args.seed)
    print(f"linear rollout agrees with MJX: {verification}")
    setup_s = time.perf_counter() - started
    lambda_max = float(np.linalg.eigvalsh(qp.Q)[-1])

    def gap(u):
        return qp.objective(u) - f_star

    runs = make_runs()
    mppi_started = time.perf_counter()
    results = run_mppi(task, runs, linear_rollout, iterations, args.seed, gap)
    mppi_s = time.perf_counter() - mppi_started
    fd_started = time.perf_counter()
    fd_results = [run_finite_differences(task, qp, linear_rollout, iterations, args.seed, step, gap) for step in FD_STEPS]
    fd_s = time.perf_counter() - fd_started

    marks = checkpoints(iterations)
    points = curve_indices(iterations)
    curves = []
    for run in runs:
        result = results[run]
        steps = result["step_size"]
        curves.append(
            dict(
                label=f"sigma^2 = {run.sigma_sq:g}, tau = {run.temperature:g}, {POLICY_LABEL[run.policy]}",
                policy=run.policy,
                panels=list(run.panels),
                sigma_sq=run.sigma_sq,
                temperature=run.temperature,
                eta=None if run.policy == "adaptive" else float(steps[0]),
                L_sigma=float(lipschitz_constant(qp.Q, np.full(task.num_decisions, run.sigma_sq), run.temperature)),
                L_sigma_planner=result["planner_lipschitz"],
                step_size_quantiles=dict(zip(("min", "median", "max"), map(float, np.quantile(steps, [0.0, 0.5, 1.0]))))
                if run.policy == "adaptive"
                else None,
                gap_at={str(k): float(result["gap"][k]) for k in marks},
                mean_feasible_at={str(k): bool(result["feasible"][k]) for k in marks},
                mean_feasible_fraction=float(result["feasible"].mean()),
                curve=dict(
                    iteration=points.tolist(),
                    gap=result["gap"][points].tolist(),
                    mean_feasible=result["feasible"][points].tolist(),
                ),
                _gap=result["gap"],
            )
        )
    fd_runs = [
        dict(
            label=f"finite differences + projection, step {step:g}",
            perturbation=FD_PERTURBATION,
            step=step,
            step_times_lambda_max=step * lambda_max,
            stable=step * lambda_max < 2.0,
            num_samples=NUM_SAMPLES,
            projection="CVXPY (Clarabel) Euclidean projection onto C every iteration",
            seconds_per_iteration=fd["seconds_per_iteration"],
            gap_at={str(k): float(fd["gap"][k]) for k in marks},
            curve=dict(iteration=points.tolist(), gap=fd["gap"][points].tolist()),
            _gap=fd["gap"],
        )
        for step, fd in zip(FD_STEPS, fd_results)
    ]
    summarise(curves, fd_runs)
    sentences = verdicts(curves, fd_runs, marks[-1])
    plot(args.out / "lqr_figure.png", curves, fd_runs, iterations)

    record = dict(
        description="Paper's LQR figure: optimality gap f(mu_k) - f* of the MPPI mean (fig:LQR)",
        rollout="pure-JAX linear model x = M u + F x0 of the double integrator (scripts/lqr_linear_rollout.py), "
        "not MJX; verified against the MJX rollout",
        verification=verification,
        task="double_integrator",
        iterations=iterations,
        num_samples=NUM_SAMPLES,
        antithetic=True,
        seed=args.seed,
        dtype="float64",
        f_star=f_star,
        f_initial=qp.objective(np.zeros(task.num_decisions)),
        lambda_max_Q=lambda_max,
        adaptive_step_bounds=[PlannerConfig.adaptive_min_step, PlannerConfig.adaptive_max_step],
        speed_measure=dict(target_factor=TARGET_FACTOR, tail_fraction=TAIL_FRACTION, tie_band=TIE_BAND),
        checkpoints=marks,
        mean_feasible_fraction=float(np.mean([results[run]["feasible"].mean() for run in runs])),
        curves=[public(c) for c in curves],
        finite_differences=[public(fd) for fd in fd_runs],
        verdicts=sentences,
        machine=machine_info(),
    )
    record["runtime_s"] = dict(setup=setup_s, mppi=mppi_s, finite_differences=fd_s, total=time.perf_counter() - started)
    (args.out / "lqr_results.md").write_text(markdown(curves, fd_runs, marks, sentences, record))
    (args.out / "lqr_figure.json").write_text(json.dumps(record, indent=1))
    for panel in ("left", "middle", "right"):
        print(sentences[panel])
    print(f"wrote lqr_figure.png, lqr_figure.json, lqr_results.md to {args.out} in {record['runtime_s']['total']:.1f} s")
    return record


if __name__ == "__main__":
    main(sys.argv[1:])
