"""Compare the update rules at equal rollout budget per control step (issue 16, item 4).

Methods (``[planner] algorithm`` / ``family``; mjx_mppi/core/algorithms/,
docs/algorithms.md),
each with K iterations of N = B / K samples per control step (B the budget, N rounded down to
even for antithetic pairs; every iteration also rolls out the mean, the same for every method):

- MPPI (K = 1) and MPPI (K = 10): the paper's fixed-covariance Gaussian, unit step.
- Log-MPPI (K = 1): the normal log-normal family of the same variance (``family="log-mppi"``).
- cov-adapt (K = 10): the Gaussian with learned diagonal sigma, natural-gradient step.
- CEM (K = 10): elites refit (mean and variance), smoothed.
- predictive sampling (K = 10): the mean jumps to the cheapest feasible candidate.

Rules, fixed before any run (also at the top of the generated docs/algorithms_results.md):

1. Hyperparameters, the same for every method: the initial sigma and tau of the task file (for
   the LQR the paper's sigma^2 = 1e-4, tau = 1); unit step (``step_size="mppi"``; CEM's step is
   its smoothing); antithetic sampling; the applied plan is the mean (``plan_choice="mean"``,
   Algorithm 1); the library's defaults for the methods' own options (CEM elite fraction 0.1,
   smoothing 0.9; sigma kept in [0.1, 10] x the initial sigma for cov-adapt and CEM). The
   task files' sigma and tau were tuned for MPPI (K = 1) (docs/dubins_table.md,
   docs/scenes/README.md), so the rule favours MPPI, not its rivals.
2. K = 1 for MPPI (K = 1) and Log-MPPI (the paper's table), K = 10 for the rest.
3. Budget B per control step: the task file's N (Dubins 1024, scenes 256); the LQR 10,000
   (the paper's N = 1000 at K = 10).
4. LQR (the paper's problem, the pure-JAX linear rollout of scripts/lqr_linear_rollout.py,
   float64, checked against MJX there): open loop from u = 0, P control steps (``--lqr-steps``)
   of K iterations each on the same problem. Gap of the applied plan f(mean) - f* (CVXPY)
   after each control step; target: gap <= 1 % of f*; control steps to target (first step at
   or below it; "never" within P).
5. Closed loop (Dubins and ``--scenes``): C MuJoCo plant, the task file's MPC settings.
   Success, executed cost, collision episodes, acceptance, ESS, ms per MPC step.
6. Statistics: seeds 0..S-1 (``--seeds``, the same for every method); mean and 95 % percentile
   bootstrap interval over seeds (it stays inside the quantity's range); rates k/n with the
   95 % Wilson interval; a method "wins" a metric when the 95 %
   paired t-interval of its difference to every other method excludes 0 in its favour
   (success: the Wilson intervals do not overlap), else it ties with those it does not beat.
   Added after the runs, on seeing episodes stop at MPC step 0 with cost 0: executed costs are
   compared over the seeds every method solved (a failed episode's cost covers however many
   steps it ran), and the table gives the cost over the successful episodes beside the raw one.

Outputs (``--out``, default docs/; the JSON in ``--results``, default benchmarks/results/):
algorithms_<part>.json per part (rewritten after every
method) and algorithms_results.md from all parts found. ``--part lqr|dubins|scenes`` runs one
part (the LQR part sets ``jax_enable_x64``, so parts run as separate processes). Usage:
``python scripts/compare_algorithms.py --part lqr --seeds 20 [--lqr-steps 300]``,
``python scripts/compare_algorithms.py --part dubins --seeds 20``,
``python scripts/compare_algorithms.py --part scenes --scenes pusher cartpole_swingup --seeds 20``
(add
``--resume`` to keep the methods a stopped run finished: each method's JSON entry records when it
ran, so its times are of that run);
``python scripts/compare_algorithms.py`` (no part) rewrites the markdown from the parts' JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.machine import machine_info
from benchmarks.stats import mean_interval, t_interval, wilson
from mjx_mppi import MpcConfig, Planner, Settings, load_settings, load_task, run_mpc

REPO = Path(__file__).resolve().parents[1]
LQR_SIGMA, LQR_TAU, LQR_BUDGET = 0.01, 1.0, 10_000
TARGET_FRACTION = 0.01  # LQR target: gap <= 1 % of f*
HYPERPARAMETER_RULE = (
    "Initial sigma and tau of the task file (LQR: the paper's sigma^2 = 1e-4, tau = 1), unit step "
    "(CEM: its "
    "smoothing), antithetic sampling, the mean applied (plan_choice='mean'), library defaults for "
    "the methods' own "
    "options (CEM elite fraction 0.1, smoothing 0.9; sigma in [0.1, 10] x initial sigma for "
    "cov-adapt and CEM): the "
    "same for every method. K = 1 for MPPI (K = 1) and Log-MPPI, K = 10 for the others; N = budget "
    "/ K."
)


@dataclasses.dataclass(frozen=True)
class Method:
    key: str
    label: str
    algorithm: str
    iterations: int
    options: tuple = ()  # the algorithm's own options, (name, value) pairs

    def config(self, task, budget: int, **overrides) -> Settings:
        """The method's settings on ``task`` at ``budget`` sample rollouts per control step."""
        num_samples = 2 * (budget // self.iterations // 2)
        # The unit step for every method: set before the algorithm changes, so that a rule
        # without a step_size option (CEM, predictive sampling) drops the file's one.
        return load_settings(task.source, step_size="mppi").replace(
            num_samples=num_samples,
            iterations=self.iterations,
            algorithm=self.algorithm,
            plan_choice="mean",
            antithetic=True,
            tolerance=0.0,
            **dict(self.options),
            **overrides,
        )


UNIT_STEP = (("step_size", "mppi"),)
METHODS = (
    Method("mppi_k1", "MPPI (K = 1)", "mppi", 1, (("family", "gaussian"), *UNIT_STEP)),
    Method("mppi_k10", "MPPI (K = 10)", "mppi", 10, (("family", "gaussian"), *UNIT_STEP)),
    Method("log_mppi", "Log-MPPI (K = 1)", "mppi", 1, (("family", "log-mppi"), *UNIT_STEP)),
    Method("cov_adapt", "cov-adapt (K = 10)", "cov-adapt", 10, UNIT_STEP),
    Method("cem", "CEM (K = 10)", "cem", 10),
    Method("predictive", "predictive sampling (K = 10)", "predictive", 10),
)


def sigma_mean(state) -> np.ndarray:
    """The mean sampling standard deviation of each state in a batch (or of one state)."""
    return np.sqrt(np.asarray(jax.vmap(lambda s: jnp.mean(s.family.covariance(s.theta)))(state)))


# -- LQR ---------------------------------------------------------------------------------------


def lqr_method(
    method: Method, task, rollout, qp, f_star: float, seeds: list[int], steps: int
) -> dict:
    """P control steps of one method on the LQR, vmapped over seeds; per-seed gap curves."""
    config = method.config(task, LQR_BUDGET, sigma=LQR_SIGMA, temperature=LQR_TAU)
    planner = Planner(task, config, rollout=rollout)
    state = jax.tree.map(lambda *leaves: jnp.stack(leaves), *(planner.init(seed=s) for s in seeds))
    run = jax.jit(jax.vmap(functools.partial(planner.optimize, num_iterations=method.iterations)))
    means = jax.jit(jax.vmap(lambda s: s.family.mean(s.theta)))
    gaps, feasible, ess, acceptance = [], [], [], []
    start = time.perf_counter()
    for _ in range(steps):
        state, info = run(state)
        mean = np.asarray(means(state), np.float64)
        gaps.append(np.array([qp.objective(u.reshape(-1)) - f_star for u in mean]))
        feasible.append([qp.is_feasible(u.reshape(-1), tol=1e-9) for u in mean])
        ess.append(np.asarray(info.ess).mean(axis=1))
        acceptance.append(np.asarray(info.acceptance).mean(axis=1))
    gaps = np.stack(gaps, axis=1)  # (S, P)
    target = TARGET_FRACTION * f_star
    reached = [int(np.argmax(g <= target)) + 1 if (g <= target).any() else None for g in gaps]
    return dict(
        label=method.label,
        num_samples=config.sampling.num_samples,
        iterations=method.iterations,
        seconds=time.perf_counter() - start,
        gap_curve_mean=np.mean(gaps, axis=0).tolist(),
        gap_at={
            str(p): mean_interval(gaps[:, p - 1])
            for p in sorted({max(1, steps // 10), steps // 2, steps})
        },
        per_seed_final_gap=gaps[:, -1].tolist(),
        steps_to_target=reached,
        reached=wilson(sum(r is not None for r in reached), len(reached)),
        steps_to_target_reached=mean_interval([r for r in reached if r is not None])
        if any(reached)
        else None,
        final_feasible=int(np.sum(feasible[-1])),
        ess=mean_interval(np.mean(ess, axis=0)),
        acceptance=mean_interval(np.mean(acceptance, axis=0)),
        final_sigma=mean_interval(sigma_mean(state)),
    )


def run_lqr(args, record: dict, write) -> None:
    """The LQR part (float64, linear rollout), every method, JSON after each."""
    jax.config.update("jax_enable_x64", True)
    from lqr_linear_rollout import make_linear_rollout
    from mjx_mppi.baselines import _baselines as baselines

    task = load_task("double_integrator")
    qp = baselines.lqr_qp(task)
    _, f_star = baselines.solve_qp(qp)
    rollout = make_linear_rollout(task, qp)
    part = record.setdefault("lqr", {})
    if args.resume and part.get("methods") and part.get("control_steps") != args.lqr_steps:
        raise SystemExit(
            f"--resume: the LQR part ran {part.get('control_steps')} control steps, not "
            f"{args.lqr_steps}"
        )
    methods = part.get("methods", {}) if args.resume else {}
    part.update(
        f_star=f_star,
        target=TARGET_FRACTION * f_star,
        budget=LQR_BUDGET,
        control_steps=args.lqr_steps,
        sigma=LQR_SIGMA,
        temperature=LQR_TAU,
        seeds=args.seeds,
        methods=methods,
    )
    for method in METHODS:
        if method.key in methods:
            continue  # --resume: run before with the same seeds and control steps
        part["methods"][method.key] = lqr_method(
            method, task, rollout, qp, f_star, list(range(args.seeds)), args.lqr_steps
        )
        print(
            f"lqr {method.label}: final gap "
            f"{part['methods'][method.key]['gap_at'][str(args.lqr_steps)]['mean']:.4g}",
            flush=True,
        )
        write()


# -- closed loop ---------------------------------------------------------------------------------


def episode(planner: Planner, mpc_config: MpcConfig, seed: int) -> dict:
    """One closed-loop episode's metrics, with the ESS and F_hat the planner reported."""
    ess, free_energy, sigma = [], [], []

    def on_step(step, result, info):
        ess.append(float(np.mean(result.diagnostics.ess)))
        free_energy.append(float(result.diagnostics.free_energy[-1]))
        sigma.append(
            float(np.sqrt(np.mean(np.asarray(result.state.family.covariance(result.state.theta)))))
        )

    result = run_mpc(planner, mpc_config, seed=seed, on_step=on_step)
    metrics = result.metrics()
    finite_f = [f for f in free_energy if math.isfinite(f)]
    return dict(
        seed=seed,
        success=bool(result.success),
        executed_cost=float(result.executed_cost),
        collided=bool(result.collisions > 0),
        collisions=int(result.collisions),
        steps=int(result.steps),
        mean_acceptance=metrics["mean_acceptance"],
        mean_ess=float(np.mean(ess)) if ess else 0.0,
        mean_free_energy=float(np.mean(finite_f)) if finite_f else math.nan,
        mean_sigma=float(np.mean(sigma)) if sigma else math.nan,
        time_per_step_s=metrics["time_per_step_s"],
        compile_time_s=metrics["compile_time_s"],
        reason=result.reason,
    )


def closed_loop_summary(episodes: list[dict]) -> dict:
    """Each per-episode quantity's mean with its bootstrap interval (episodes that stopped
    before their first step have no mean ESS or sigma: left out and counted as ``missing``),
    and the success and collision rates with Wilson intervals. The markdown recomputes it from
    the episodes, so a table written from an older JSON uses these intervals too."""
    summary = {
        name: mean_interval([e[name] for e in episodes])
        for name in (
            "executed_cost",
            "mean_acceptance",
            "mean_ess",
            "mean_free_energy",
            "mean_sigma",
            "steps",
            "time_per_step_s",
        )
    }
    summary["success"] = wilson(sum(e["success"] for e in episodes), len(episodes))
    summary["collision"] = wilson(sum(e["collided"] for e in episodes), len(episodes))
    return summary


def closed_loop_method(method: Method, task, seeds: list[int], max_steps: int | None) -> dict:
    """Every seed of one method on one scene (one planner: its compiled step is reused)."""
    config = method.config(task, load_settings(task.source).sampling.num_samples)
    # on_infeasible = "stop": the rule the published table ran under (before the fallback).
    mpc_config = load_settings(task.source, max_steps=max_steps, on_infeasible="stop").mpc
    planner = Planner(task, config)
    episodes = [episode(planner, mpc_config, seed) for seed in seeds]
    return dict(
        label=method.label,
        num_samples=config.sampling.num_samples,
        iterations=method.iterations,
        summary=closed_loop_summary(episodes),
        episodes=episodes,
        ran=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    )


def run_closed_loop(scene: str, args, record: dict, write) -> None:
    """One scene's closed-loop part, every method, JSON after each."""
    task = load_task(scene)
    part = record.setdefault(scene, {})
    if args.resume and part.get("methods") and part.get("max_steps") != args.mpc_steps:
        raise SystemExit(
            f"--resume: {scene} ran with max_steps {part.get('max_steps')}, not {args.mpc_steps}"
        )
    own = load_settings(task.source)
    part.update(
        budget=own.sampling.num_samples,
        seeds=args.seeds,
        max_steps=args.mpc_steps,
        sigma=own.algorithm.sigma,
        temperature=own.algorithm.temperature,
    )
    methods = part.setdefault("methods", {})
    for method in METHODS:
        if args.resume and method.key in methods:
            continue  # run before with the same seeds (checked in main) and step limit (above)
        methods[method.key] = closed_loop_method(
            method, task, list(range(args.seeds)), args.mpc_steps
        )
        s = methods[method.key]["summary"]
        print(
            f"{scene} {method.label}: success {s['success']['k']}/{s['success']['n']}, executed "
            "cost "
            f"{s['executed_cost']['mean']:.1f}",
            flush=True,
        )
        write()


# -- verdicts and the report -----------------------------------------------------------------------


def paired_winner(per_seed: dict[str, list[float]], lower_is_better: bool = True) -> str:
    """'X wins' when X's 95 % paired t-interval against every other method excludes 0 in its
    favour, else 'X best; ties with ...' naming those it does not beat."""
    if len(per_seed) == 1:
        return f"only {next(iter(per_seed))} has run"
    sign = 1.0 if lower_is_better else -1.0
    means = {k: float(np.mean(v)) for k, v in per_seed.items()}
    best = min(means, key=lambda k: sign * means[k])
    ties = []
    for other, values in per_seed.items():
        if other == best:
            continue
        diff = t_interval(sign * (np.asarray(per_seed[best]) - np.asarray(values)))
        if diff["hi"] is None or diff["hi"] >= 0:
            ties.append(other)
    return f"{best} wins" if not ties else f"{best} best; ties with {', '.join(ties)}"


def success_winner(summaries: dict[str, dict]) -> str:
    """The highest success rate; a win when one method has it and its Wilson interval lies above
    every other's; otherwise the methods sharing it and those whose interval reaches theirs."""
    if len(summaries) == 1:
        return f"only {next(iter(summaries))} has run"
    top = max(s["success"]["rate"] for s in summaries.values())
    best = [k for k, s in summaries.items() if s["success"]["rate"] == top]
    low = min(summaries[k]["success"]["lo"] for k in best)
    ties = [k for k in summaries if k not in best and summaries[k]["success"]["hi"] >= low]
    if len(best) == 1 and not ties:
        return f"{best[0]} wins"
    return f"highest rate {', '.join(best)}" + (
        f"; within their intervals: {', '.join(ties)}" if ties else ""
    )


def ci(entry: dict | None, fmt: str = ".3g") -> str:
    """``mean [lo, hi]`` of an interval (``-`` when absent, ``n/a`` with no value to average;
    ``(k missing)`` where some episodes had none)."""
    if entry is None:
        return "-"
    if entry.get("mean") is None or not math.isfinite(entry["mean"]):
        return "n/a"
    missing = f" ({entry['missing']} missing)" if entry.get("missing") else ""
    if entry.get("lo") is None:
        return f"{entry['mean']:{fmt}}{missing}"
    return f"{entry['mean']:{fmt}} [{entry['lo']:{fmt}}, {entry['hi']:{fmt}}]{missing}"


def percent(entry: dict, scale: float = 100.0) -> dict:
    """An interval with its mean and bounds times ``scale`` (fractions as percent, s as ms)."""
    return {
        k: (scale * v if isinstance(v, float) and k in ("mean", "lo", "hi") else v)
        for k, v in entry.items()
    }


def rate(entry: dict) -> str:
    return (
        f"{entry['k']}/{entry['n']} ({100 * entry['rate']:.0f} % [{100 * entry['lo']:.0f}, "
        f"{100 * entry['hi']:.0f}])"
    )


def iterations_text(method: dict) -> str:
    """Mean iterations (control steps x K) to the target over the seeds that reached it."""
    reached = method["steps_to_target_reached"]
    return "-" if reached is None else f"{reached['mean'] * method['iterations']:.0f}"


def successful_cost(method: dict) -> dict | None:
    """The interval of the executed cost over the successful episodes (None if none)."""
    costs = [e["executed_cost"] for e in method["episodes"] if e["success"]]
    return mean_interval(costs) if costs else None


def lqr_markdown(part: dict) -> list[str]:
    steps = part["control_steps"]
    checkpoints = sorted(int(p) for p in next(iter(part["methods"].values()))["gap_at"])
    lines = [
        f"## LQR (open loop, budget {part['budget']} sample rollouts per control step, {steps} "
        "control steps, "
        f"{part['seeds']} seeds; f* = {part['f_star']:.6g}, target gap <= {part['target']:.4g})",
        "",
        "| method | N x K | "
        + " | ".join(f"gap after {p} steps" for p in checkpoints)
        + " | reached target | control steps to target (reached) | iterations to target | final "
        "mean feasible"
        " | acceptance % | ESS | final sigma | s |",
        "|---" * (10 + len(checkpoints)) + "|",
    ]
    for key, m in part["methods"].items():
        gaps = " | ".join(ci(m["gap_at"][str(p)]) for p in checkpoints)
        lines.append(
            f"| {m['label']} | {m['num_samples']} x {m['iterations']} | {gaps} | "
            f"{rate(m['reached'])} | "
            f"{ci(m['steps_to_target_reached'], '.1f')} | {iterations_text(m)} | "
            f"{m['final_feasible']}/{part['seeds']} | "
            f"{ci(percent(m['acceptance']), '.1f')} | {ci(m['ess'], '.1f')} | "
            f"{ci(m['final_sigma'])} | {m['seconds']:.0f} |"
        )
    final = {m["label"]: m["per_seed_final_gap"] for m in part["methods"].values()}
    censored = {
        m["label"]: [r if r is not None else steps + 1 for r in m["steps_to_target"]]
        for m in part["methods"].values()
    }
    lines += [
        "",
        f"- Final gap (after {steps} control steps, paired over seeds): {paired_winner(final)}.",
        f"- Control steps to target (never = {steps + 1}, paired): {paired_winner(censored)}.",
    ]
    return lines


def closed_loop_markdown(scene: str, part: dict) -> list[str]:
    lines = [
        f"## {scene} (closed loop, C MuJoCo plant, budget {part['budget']} sample rollouts per MPC "
        "step, "
        f"sigma = {part['sigma']}, tau = {part['temperature']}, {part['seeds']} seeds)",
        "",
        "| method | N x K | success | collision episodes | executed cost | executed cost "
        "(successful) | "
        "acceptance % | ESS | mean sigma | MPC steps | ms per step |",
        "|---" * 11 + "|",
    ]
    for key, m in part["methods"].items():
        s = closed_loop_summary(m["episodes"])
        lines.append(
            f"| {m['label']} | {m['num_samples']} x {m['iterations']} | {rate(s['success'])} | "
            f"{rate(s['collision'])} | {ci(s['executed_cost'], '.1f')} | "
            f"{ci(successful_cost(m), '.1f')} | "
            f"{ci(percent(s['mean_acceptance']), '.1f')} | "
            f"{ci(s['mean_ess'], '.1f')} | {ci(s['mean_sigma'])} | {ci(s['steps'], '.1f')} | "
            f"{ci(percent(s['time_per_step_s'], 1000), '.0f')} |"
        )
    methods = part["methods"].values()
    common = [i for i in range(part["seeds"]) if all(m["episodes"][i]["success"] for m in methods)]
    cost = {m["label"]: [m["episodes"][i]["executed_cost"] for i in common] for m in methods}
    lines += [
        "",
        f"- Success: {success_winner({m['label']: m['summary'] for m in methods})}.",
        f"- Executed cost, paired over the {len(common)} seeds every method solved (a failed "
        "episode's cost "
        f"covers however many steps it ran, so it is not compared): "
        + (paired_winner(cost) if len(common) > 1 else "too few seeds")
        + ".",
    ]
    missing = [m.label for m in METHODS if m.key not in part["methods"]]
    if missing:
        lines.append(f"- Not run (the part stopped before them): {', '.join(missing)}.")
    return lines


def markdown(record: dict, machine_lines: list[str]) -> str:
    lines = [
        "# Update rules at equal rollout budget (generated by scripts/compare_algorithms.py)",
        "",
        "Machines (times are of these, shared with other jobs): " + "; ".join(machine_lines) + ".",
        "",
        "## Rules, fixed before the run",
        "",
        f"- Hyperparameters: {HYPERPARAMETER_RULE}",
        "- Statistics: mean [95 % bootstrap interval] over seeds (episodes without a value, e.g. "
        "stopped before their first step, left out and counted as missing); rates k/n "
        "(% [95 % Wilson]); a method "
        "wins a metric when "
        "its 95 % paired t-interval against every other method excludes 0 in its favour (success: "
        "Wilson "
        "intervals that do not overlap), else it is best and ties with those it does not beat.",
        "- Changed after the runs, in presentation only: the closed-loop means' intervals are "
        "recomputed from the stored episodes as bootstrap intervals (the runs used t-intervals, "
        "which left the range of bounded quantities); the LQR part's stored intervals are shown "
        "as stored.",
        "- Added after the runs (episodes stopped at MPC step 0 with cost 0): executed costs are "
        "compared over the "
        "seeds every method solved; the tables give the cost over successful episodes beside the "
        "raw one.",
        "",
    ]
    if "lqr" in record:
        lines += lqr_markdown(record["lqr"]) + [""]
    for scene, part in record.items():
        if isinstance(part, dict) and "methods" in part and scene != "lqr":
            lines += closed_loop_markdown(scene, part) + [""]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--part",
        choices=("lqr", "dubins", "scenes"),
        help="the part to run (default: none; the markdown is rewritten from the parts' JSON)",
    )
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument(
        "--lqr-steps", type=int, default=300, help="LQR control steps (budget each)"
    )
    parser.add_argument("--scenes", nargs="+", default=["pusher", "cartpole_swingup"])
    parser.add_argument(
        "--mpc-steps",
        type=int,
        help="closed-loop step limit (default: the task file's; smaller "
        "only for smoke tests, the results then mean nothing)",
    )
    parser.add_argument("--out", type=Path, default=REPO / "docs", help="folder of the markdown")
    parser.add_argument(
        "--results",
        type=Path,
        default=None,
        help="folder of the JSON (default: benchmarks/results/, or --out when --out is given)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the part's JSON and run only the methods it lacks (same seeds and step limit)",
    )
    args = parser.parse_args(argv)
    if args.results is None:
        args.results = REPO / "benchmarks" / "results" if args.out == REPO / "docs" else args.out
    args.out.mkdir(parents=True, exist_ok=True)
    args.results.mkdir(parents=True, exist_ok=True)
    # One JSON per part, so parts can run as parallel processes; the markdown joins them.
    record = {"machine": {k: str(v) for k, v in machine_info().items()}, "seeds": args.seeds}
    previous = args.results / f"algorithms_{args.part}.json"
    if args.resume and args.part and previous.exists():
        record = json.loads(previous.read_text())
        if record.get("seeds") != args.seeds:
            parser.error(f"--resume: {previous} has {record.get('seeds')} seeds, not {args.seeds}")
    args.resume = args.resume and bool(args.part)

    def write():
        if args.part:
            path = args.results / f"algorithms_{args.part}.json"
            path.write_text(json.dumps(record, indent=1, default=float))
        parts = {}
        for name in ("lqr", "dubins", "scenes"):
            path = args.results / f"algorithms_{name}.json"
            if path.exists():
                parts.update(json.loads(path.read_text()))
        (args.out / "algorithms_results.md").write_text(markdown(parts, machines(args.results)))

    if args.part == "lqr":
        run_lqr(args, record, write)
    elif args.part == "dubins":
        run_closed_loop("dubins_car", args, record, write)
    elif args.part == "scenes":
        for scene in args.scenes:
            run_closed_loop(scene, args, record, write)
    write()
    return record


def machines(out: Path) -> list[str]:
    """``part: cpu, device, date`` of every part's JSON in ``out``."""
    found = []
    for name in ("lqr", "dubins", "scenes"):
        path = out / f"algorithms_{name}.json"
        if path.exists():
            m = json.loads(path.read_text())["machine"]
            found.append(
                f"{name}: {m.get('cpu')} ({m.get('cpu_cores')} cores), device {m.get('device')}, "
                f"{m.get('date')}"
            )
    return found


if __name__ == "__main__":
    main()
