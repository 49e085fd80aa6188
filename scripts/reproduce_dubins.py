"""Reproduce the paper's Dubins car table (section 5.2, tab:dubins) and figure (fig:dubins),
with the hyperparameters chosen by a rule stated before the run and intervals on every number.

Closed-loop MPC on this project's cluttered Dubins scene (``load_task("dubins_car")``,
docs/dubins_scene.md) with the task file's settings (N = 1024 antithetic samples, T = 20, unit
step, mean initialised at zero and shifted one step between MPC steps, at most 50 MPC steps,
success inside the 2 m disk around the goal), the plant being C MuJoCo (``plant="mujoco"``).

Rules, fixed before any result was seen (they are also written, before the results, at the
top of docs/dubins_table.md):

1. Tuning rule (sigma, tau). Grid: sigma in {0.5, 1.0, 1.5, 2.0, 3.0} rad/s x tau in
   {1, 10, 100}. Each cell runs classical MPPI (K = 1, Gaussian family, plan_choice="mean",
   N = 1024) on the tuning seeds 1000..1019, disjoint from the table's seeds 0..19. The chosen
   cell is the one with the highest success rate; ties are broken by the lower mean executed
   cost (then by the smaller sigma, then the smaller tau). Every cell is published.
2. Tolerance rule (the stopping-rule row). tolerance = the median, over every MPC step of every
   seed of the M-MPPI (K = 10, mean) row, of ``||grad F_hat||_P`` at that step's last (10th)
   iteration. The row "M-MPPI (K = 10, tol)" then runs K <= 10 with that tolerance; it reports
   the iterations per MPC step (against 10) and the executed-cost difference to K = 10.
3. Statistics. Seeds 0..S-1 (``--seeds``, default 20), the same for every row. Continuous
   metrics: mean and 95 % t-interval over seeds (``t_{0.975, n-1} s / sqrt(n)``). Rates
   (success, collision): k/n with the 95 % Wilson score interval. Differences between two rows:
   the 95 % paired t-interval of the per-seed differences (every row runs the same seeds, and a
   seed gives the same first batch to every Gaussian row). Route choice: Fisher's exact test
   (two-sided) on the 2x2 table (route A, not route A) x (row 1, row 2). A claim "holds" when
   the interval of the difference excludes 0 in the claimed direction, is "reversed" when it
   excludes 0 in the other, and is "not shown" otherwise.

Rows (all at the chosen sigma, tau): MPPI (K = 1), Log-MPPI (K = 1), M-MPPI (K = 5) and
(K = 10), each with plan_choice="mean" (the paper's Algorithm 1: the applied plan is the final
mean) and again with plan_choice="best" (ablation: the cheaper of the mean and the best
feasible sample seen); an equal-rollout-budget row, MPPI (K = 1) with N = 10240 (10 x 1024
rollouts per MPC step, as K = 10 with N = 1024); and the stopping-rule row (rule 2).

- Log-MPPI: Log-MPPI's normal log-normal noise (``LogNormalMixtureFamily.with_variance``),
  variance matched to MPPI's (``sigma_n = sigma``, ``mu_ln = -sigma_ln^2``, so ``Var(n l) =
  sigma^2``) with ``sigma_ln = 0.222``, the spread that the authors' code (log-MPPI_ros) derives
  from its default noise (std_n = 0.046: ``sigma_ln = sqrt(e^v (e^v - 1))``, v = 0.046); its
  tails are heavier (kurtosis 3.65, not 3).

Per episode: runtime (``MpcResult.wall_time``, compilation excluded) and per MPC step; sample
acceptance (feasible fraction, averaged over a step's iterations, then over steps); average
plan cost (cost f0 of the applied plan over its horizon, averaged over MPC steps); executed
cost (task cost along the executed path; a failed episode runs all 50 steps); success; collision
(an executed state with clearance below the margin, C MuJoCo ``mj_geomDistance``); iterations
per MPC step; best-sample steps (MPC steps whose applied plan was the best sample, not the mean;
always 0 under plan_choice="mean"); route: "A" through the gate ``pillar_spine_0`` /
``pillar_front_0``, "B" over the top of the spine, else "other" (docs/dubins_scene.md).

The grid reuses one compiled planner for all its cells: sigma (in the family) and tau (in the
hyperparameters) are arrays of the planner state (mjx_mppi/core/_planner.py), so ``RetunedPlanner``
sets them per cell in ``init`` without recompiling; likewise the tolerance row reuses the K = 10
planner. Runs every row on one JAX device (``jax.devices()[0]``: the GPU if there is one).

Outputs (``--out``, default docs/; the JSON in ``--results``, default benchmarks/results/):
dubins_table.md (rules, grid, table, generated verdicts),
dubins_table.json (everything, with machine, device, versions and date), dubins_grid.json (the
grid alone, written as soon as it is done) and dubins_trajectories.png (the paper's figure:
executed paths of MPPI (K = 1) and M-MPPI (K = 10), plan_choice="mean", first seed; blue where
the state reached is safe, red where not).
``--grid-only`` runs the grid only; ``--table-only`` runs the table at ``--sigma``/``--tau`` or at
the choice read from ``--grid-json`` (a dubins_grid.json), so the two can run as separate calls.
``--quick`` (2 seeds, 2 tuning seeds, 3 MPC steps, N = 64) is a smoke test; its numbers mean
nothing.
Usage: ``python scripts/reproduce_dubins.py [--seeds 20] [--tuning-seeds 20] [--quick] [--out
DIR]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import fisher_exact
from tqdm import tqdm

import draw_dubins_scene as scene
from benchmarks.machine import machine_info
from benchmarks.stats import mean_interval, t_interval, wilson
from mjx_mppi import MpcResult, Planner, load_settings, load_task, run_mpc
from mjx_mppi.core._families import LOG_MPPI_SIGMA_LN, GaussianFamily, LogNormalMixtureFamily

REPO = Path(__file__).resolve().parents[1]
QUICK = dict(seeds=2, tuning_seeds=2, max_steps=3, num_samples=64)
GRID_SIGMAS = (0.5, 1.0, 1.5, 2.0, 3.0)
GRID_TAUS = (1.0, 10.0, 100.0)
TUNING_SEED0 = 1000
EQUAL_BUDGET_FACTOR = 10  # K = 1 with 10 N rollouts per MPC step, against K = 10 with N
TUNING_RULE = (
    "Grid sigma in {0.5, 1.0, 1.5, 2.0, 3.0} x tau in {1, 10, 100}; each cell runs classical MPPI "
    "(K = 1, Gaussian, "
    'plan_choice="mean", N = 1024) on the tuning seeds 1000..1019 (disjoint from the table\'s '
    "seeds 0..19). Chosen: "
    "the cell with the highest success rate; ties broken by the lower mean executed cost (then the "
    "smaller sigma, "
    "then the smaller tau)."
)
TOLERANCE_RULE = (
    "tolerance = the median, over every MPC step of every seed of the M-MPPI (K = 10, mean) row, "
    "of ||grad F_hat||_P "
    "at the step's last (10th) iteration; the stopping-rule row runs K <= 10 with it."
)
STATISTICS_RULE = (
    "Mean and 95 % t-interval over seeds for continuous metrics; k/n with the 95 % Wilson interval "
    "for rates; "
    "the 95 % paired t-interval of per-seed differences between rows (same seeds in every row); "
    "Fisher's exact test "
    "(two-sided) on route A vs not between two rows. A claim holds when the interval of the "
    "difference excludes 0 "
    "in the claimed direction, is reversed when it excludes 0 in the other direction, and is not "
    "shown otherwise."
)
# The paper's Table 1, for comparison: runtime (s), acceptance (fraction), average cost.
PAPER = {
    "mppi_k1": (16.8, 0.75, 26.14),
    "log_mppi_k1": (17.1, 0.75, 24.3),
    "m_mppi_k5": (34.4, 0.79, 23.98),
    "m_mppi_k10": (47.8, 0.80, 23.85),
}
CONTINUOUS = (
    "executed_cost",
    "average_plan_cost",
    "mean_acceptance",
    "mean_iterations",
    "steps",
    "time_per_step_s",
    "wall_time_s",
    "best_sample_steps",
    "min_clearance",
)


@dataclasses.dataclass(frozen=True)
class Row:
    """One row of the table."""

    key: str
    name: str
    iterations: int
    log_mppi: bool = False
    plan_choice: str = "mean"
    samples_factor: int = 1
    stopping_rule: bool = False


ROWS = (
    Row("mppi_k1", "MPPI (K = 1)", 1),
    Row("log_mppi_k1", "Log-MPPI (K = 1)", 1, log_mppi=True),
    Row("m_mppi_k5", "M-MPPI (K = 5)", 5),
    Row("m_mppi_k10", "M-MPPI (K = 10)", 10),
    Row("mppi_k1_best", "MPPI (K = 1)", 1, plan_choice="best"),
    Row("log_mppi_k1_best", "Log-MPPI (K = 1)", 1, log_mppi=True, plan_choice="best"),
    Row("m_mppi_k5_best", "M-MPPI (K = 5)", 5, plan_choice="best"),
    Row("m_mppi_k10_best", "M-MPPI (K = 10)", 10, plan_choice="best"),
    Row(
        "mppi_k1_budget",
        f"MPPI (K = 1, {EQUAL_BUDGET_FACTOR} N samples)",
        1,
        samples_factor=EQUAL_BUDGET_FACTOR,
    ),
    Row("m_mppi_k10_tol", "M-MPPI (K = 10, tol)", 10, stopping_rule=True),
)


class RetunedPlanner(Planner):
    """A planner whose sigma (Gaussian family), tau and tolerance are set per episode.

    They are arrays of the planner state (mjx_mppi/core/_planner.py), so changing them in ``init``
    reuses the compiled step: one compilation serves every cell of the grid."""

    overrides: dict = {}

    def retune(self, **overrides) -> RetunedPlanner:
        self.overrides = {k: v for k, v in overrides.items() if v is not None}
        return self

    def init(self, *args, **kwargs):
        state = super().init(*args, **kwargs)
        o, dtype = self.overrides, state.hyper.temperature.dtype
        hyper = state.hyper._replace(
            **{k: jnp.asarray(o[k], dtype) for k in ("temperature", "tolerance") if k in o}
        )
        family = state.family
        if "sigma" in o:
            family = GaussianFamily.make(
                o["sigma"], self.task.horizon, self.task.nu, family.antithetic
            )
        return state._replace(hyper=hyper, family=family)


def make_planner(task, row: Row, sigma: float, tau: float, num_samples: int) -> RetunedPlanner:
    config = load_settings(
        task.source,
        iterations=row.iterations,
        num_samples=num_samples * row.samples_factor,
        step_size="mppi",
        sigma=sigma,
        temperature=tau,
        plan_choice=row.plan_choice,
        tolerance=0.0,
    )
    family = None
    if row.log_mppi:
        family = LogNormalMixtureFamily.with_variance(
            config.algorithm.sigma,
            LOG_MPPI_SIGMA_LN,
            task.horizon,
            task.nu,
            config.sampling.antithetic,
        )
    return RetunedPlanner(task, config, family=family)


def log_mppi_parameters(task, sigma: float) -> dict:
    family = LogNormalMixtureFamily.with_variance(
        sigma, LOG_MPPI_SIGMA_LN, task.horizon, task.nu, True
    )
    return dict(
        sigma_n=float(family.sigma_n[0, 0]),
        mu_ln=float(family.mu_ln[0, 0]),
        sigma_ln=float(family.sigma_ln[0, 0]),
        variance=float(family.covariance(None)[0, 0]),
        gaussian_variance=float(sigma) ** 2,
        kurtosis=3.0 * float(np.exp(4 * LOG_MPPI_SIGMA_LN**2)),
    )


# -- routes -----------------------------------------------------------------------------------


def _crosses(path: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the polyline ``path`` (S+1, 2) crosses the segment a-b."""
    p, q = path[:-1], path[1:]

    def side(o, x, y):
        return np.sign(
            (x[..., 0] - o[..., 0]) * (y[..., 1] - o[..., 1])
            - (x[..., 1] - o[..., 1]) * (y[..., 0] - o[..., 0])
        )

    return bool(np.any((side(p, q, a) != side(p, q, b)) & (side(a, b, p) != side(a, b, q))))


def route_of(path: np.ndarray, centres: dict[str, np.ndarray]) -> str:
    """ "A" through the gate spine_0 / front_0, "B" over the top of the spine, else "other"."""
    if _crosses(path, centres["spine_0"], centres["front_0"]):
        return "A"
    top = centres["spine_3"]
    if _crosses(path, top, top + np.array([0.0, 1e3])):
        return "B"
    return "other"


def pillar_centres(task) -> dict[str, np.ndarray]:
    _, toml = scene.load_scene()
    return {
        name.removeprefix("pillar_"): np.array([x, y])
        for name, x, y, _ in scene.pillars(task.mj_model, toml["obstacles"]["prefixes"])
    }


def run_episode(
    planner, mpc_config, seed: int, centres, keep_path: bool = True
) -> tuple[dict, MpcResult]:
    """One episode: its metrics, route, iterations and last-iteration gradient norms."""
    last_grad = []

    def on_step(step, result, info):
        last_grad.append(
            float(np.asarray(result.diagnostics.grad_norm)[result.iterations - 1])
            if result.iterations
            else math.nan
        )

    result = run_mpc(planner, mpc_config, seed=seed, on_step=on_step)
    metrics = result.metrics()
    record = dict(
        seed=seed,
        route=route_of(result.body_pos[:, :2], centres),
        **metrics,
        collided=bool(result.collisions > 0),
        mean_iterations=float(np.mean(result.iterations)) if result.steps else 0.0,
        last_grad_norm=[round(g, 6) for g in last_grad],
    )
    if keep_path:
        record["path"] = np.round(result.body_pos[:, :2], 4).tolist()
    return record, result


# -- statistics (intervals: benchmarks/stats.py) ------------------------------------------------


def summarise(episodes: list[dict]) -> dict:
    n = len(episodes)
    out = {name: mean_interval([e[name] for e in episodes]) for name in CONTINUOUS}
    out["success"] = wilson(sum(e["success"] for e in episodes), n)
    out["collision"] = wilson(sum(e["collided"] for e in episodes), n)
    out["collisions_total"] = sum(e["collisions"] for e in episodes)
    out["routes"] = {r: sum(e["route"] == r for e in episodes) for r in ("A", "B", "other")}
    out["compile_time_s"] = episodes[0]["compile_time_s"]
    out["episodes"] = n
    return out


def paired(rows: dict, a: str, b: str, metric: str) -> dict:
    """Per-seed difference a - b of ``metric`` with its paired t-interval."""
    ea, eb = rows[a]["episodes"], rows[b]["episodes"]
    assert [e["seed"] for e in ea] == [e["seed"] for e in eb]
    return dict(
        a=a, b=b, metric=metric, **t_interval([x[metric] - y[metric] for x, y in zip(ea, eb)])
    )


def route_test(rows: dict, a: str, b: str) -> dict:
    """Fisher's exact test on route A vs not, rows a and b."""
    ra, rb = rows[a]["summary"], rows[b]["summary"]
    table = [
        [ra["routes"]["A"], ra["episodes"] - ra["routes"]["A"]],
        [rb["routes"]["A"], rb["episodes"] - rb["routes"]["A"]],
    ]
    return dict(a=a, b=b, table=table, p=float(fisher_exact(table).pvalue))


def judge(diff: dict, claimed_sign: int) -> str:
    """'holds' / 'reversed' / 'not shown' for a claim that ``diff`` has sign ``claimed_sign``."""
    if diff["lo"] is None:
        return "not shown (one seed: no interval)"
    if claimed_sign * diff["lo"] > 0 and claimed_sign * diff["hi"] > 0:
        return "holds"
    if claimed_sign * diff["lo"] < 0 and claimed_sign * diff["hi"] < 0:
        return "reversed"
    return "not shown"


def fmt_ci(s: dict, fmt: str = ".1f", scale: float = 1.0) -> str:
    mean = s["mean"] * scale
    if s["lo"] is None:
        return f"{mean:{fmt}}"
    return f"{mean:{fmt}} [{s['lo'] * scale:{fmt}}, {s['hi'] * scale:{fmt}}]"


def fmt_rate(r: dict) -> str:
    return f"{r['k']}/{r['n']} ({100 * r['rate']:.0f} % [{100 * r['lo']:.0f}, {100 * r['hi']:.0f}])"


# -- the grid ---------------------------------------------------------------------------------


def choose_cell(cells: list[dict]) -> dict:
    """Rule 1: highest success rate, then lower mean executed cost, then smaller sigma, then smaller
    tau."""
    return min(
        cells,
        key=lambda c: (
            -c["summary"]["success"]["rate"],
            c["summary"]["executed_cost"]["mean"],
            c["sigma"],
            c["tau"],
        ),
    )


def run_grid(task, mpc_config, num_samples: int, tuning_seeds: list[int], centres) -> dict:
    base = Row("grid", "MPPI (K = 1)", 1)
    planner = make_planner(task, base, GRID_SIGMAS[0], GRID_TAUS[0], num_samples)
    cells = []
    started = time.perf_counter()
    with tqdm(
        total=len(GRID_SIGMAS) * len(GRID_TAUS) * len(tuning_seeds), desc="grid", unit="ep"
    ) as bar:
        for sigma in GRID_SIGMAS:
            for tau in GRID_TAUS:
                planner.retune(sigma=sigma, temperature=tau)
                episodes = []
                for seed in tuning_seeds:
                    bar.set_postfix_str(f"sigma {sigma:g}, tau {tau:g}, seed {seed}")
                    episodes.append(
                        run_episode(planner, mpc_config, seed, centres, keep_path=False)[0]
                    )
                    bar.update()
                for e in episodes:
                    e.pop("last_grad_norm")
                cells.append(
                    dict(sigma=sigma, tau=tau, summary=summarise(episodes), episodes=episodes)
                )
    chosen = choose_cell(cells)
    return planner, dict(
        rule=TUNING_RULE,
        sigmas=list(GRID_SIGMAS),
        taus=list(GRID_TAUS),
        tuning_seeds=tuning_seeds,
        num_samples=num_samples,
        max_steps=mpc_config.max_steps,
        cells=cells,
        chosen=dict(sigma=chosen["sigma"], tau=chosen["tau"]),
        runtime_s=time.perf_counter() - started,
        machine=machine_info(),
    )


# -- the table --------------------------------------------------------------------------------


def run_table(
    task,
    mpc_config,
    num_samples: int,
    seeds: list[int],
    sigma: float,
    tau: float,
    centres,
    grid_planner=None,
):
    """Every row of ``ROWS`` on ``seeds`` at (sigma, tau). ``grid_planner`` (the grid's compiled K =
    1 planner, same N)
    serves the MPPI (K = 1, mean) row, retuned to (sigma, tau): one compilation fewer."""
    rows, figure, planners = {}, {}, {}
    tolerance = None
    with tqdm(total=len(ROWS) * len(seeds), desc="table", unit="ep") as bar:
        for row in ROWS:
            if row.stopping_rule:
                grads = [g for e in rows["m_mppi_k10"]["episodes"] for g in e["last_grad_norm"]]
                tolerance = float(np.median(grads))
                planner = planners["m_mppi_k10"].retune(tolerance=tolerance)
            elif row.key == "mppi_k1" and grid_planner is not None:
                planner = planners[row.key] = grid_planner.retune(sigma=sigma, temperature=tau)
            else:
                planner = make_planner(task, row, sigma, tau, num_samples)
                planners[row.key] = planner
            episodes = []
            for seed in seeds:
                bar.set_postfix_str(f"{row.key}, seed {seed}")
                record, result = run_episode(planner, mpc_config, seed, centres)
                episodes.append(record)
                if seed == seeds[0] and row.key in ("mppi_k1", "m_mppi_k10"):
                    figure[row.key] = (record, result)
                bar.update()
            rows[row.key] = dict(
                name=row.name,
                iterations=row.iterations,
                plan_choice=row.plan_choice,
                family="normal log-normal (Log-MPPI)" if row.log_mppi else "Gaussian",
                num_samples=planner.sampling.num_samples,
                tolerance=tolerance if row.stopping_rule else 0.0,
                episodes=episodes,
                summary=summarise(episodes),
            )
    return rows, figure, tolerance


def comparisons(rows: dict) -> dict:
    """The paired differences and route tests behind the verdicts."""
    d = {}
    for plan, suffix in (("mean", ""), ("best", "_best")):
        k1, k5, k10, log = (
            f"{k}{suffix}" for k in ("mppi_k1", "m_mppi_k5", "m_mppi_k10", "log_mppi_k1")
        )
        d[plan] = dict(
            executed_k1_minus_k10=paired(rows, k1, k10, "executed_cost"),
            executed_k1_minus_k5=paired(rows, k1, k5, "executed_cost"),
            executed_k5_minus_k10=paired(rows, k5, k10, "executed_cost"),
            plan_cost_k1_minus_k10=paired(rows, k1, k10, "average_plan_cost"),
            acceptance_k10_minus_k1=paired(rows, k10, k1, "mean_acceptance"),
            acceptance_k5_minus_k1=paired(rows, k5, k1, "mean_acceptance"),
            executed_log_minus_mppi=paired(rows, log, k1, "executed_cost"),
            plan_cost_log_minus_mppi=paired(rows, log, k1, "average_plan_cost"),
            routes_k1_vs_k10=route_test(rows, k1, k10),
            routes_log_vs_mppi=route_test(rows, log, k1),
        )
    d["best_minus_mean"] = {
        k: paired(rows, f"{k}_best", k, "executed_cost")
        for k in ("mppi_k1", "log_mppi_k1", "m_mppi_k5", "m_mppi_k10")
    }
    d["equal_budget"] = dict(
        executed_budget_minus_k10=paired(rows, "mppi_k1_budget", "m_mppi_k10", "executed_cost"),
        executed_budget_minus_k1=paired(rows, "mppi_k1_budget", "mppi_k1", "executed_cost"),
        routes_budget_vs_k10=route_test(rows, "mppi_k1_budget", "m_mppi_k10"),
    )
    d["stopping_rule"] = dict(
        executed_tol_minus_k10=paired(rows, "m_mppi_k10_tol", "m_mppi_k10", "executed_cost"),
        iterations_tol=rows["m_mppi_k10_tol"]["summary"]["mean_iterations"],
        routes_tol_vs_k10=route_test(rows, "m_mppi_k10_tol", "m_mppi_k10"),
    )
    return d


def _diff_text(diff: dict, fmt: str = ".1f", scale: float = 1.0) -> str:
    return f"{fmt_ci(diff, fmt, scale)}"


def _relabel(verdict: str, holds: str, reversed_: str, not_shown: str) -> str:
    """A verdict of ``judge`` in the words of one claim."""
    replaced = verdict.replace("holds", holds).replace("reversed", reversed_)
    return replaced.replace("not shown", not_shown)


def verdicts(rows: dict, comp: dict, device: str) -> dict[str, str]:
    out = {}
    for plan in ("mean", "best"):
        c = comp[plan]
        sfx = "" if plan == "mean" else "_best"
        costs = ", ".join(
            f"K = {k} {fmt_ci(rows[key + sfx]['summary']['executed_cost'])}"
            for k, key in ((1, "mppi_k1"), (5, "m_mppi_k5"), (10, "m_mppi_k10"))
        )
        out[f"cost_falls_with_k_{plan}"] = (
            f"Lower cost with more inner iterations K (plan = {plan}): executed cost {costs}. K = "
            "1 minus K = 10: "
            f"{_diff_text(c['executed_k1_minus_k10'])} -> {judge(c['executed_k1_minus_k10'], +1)}; "
            "K = 1 minus K = 5: "
            f"{_diff_text(c['executed_k1_minus_k5'])} -> {judge(c['executed_k1_minus_k5'], +1)}; K "
            "= 5 minus K = 10: "
            f"{_diff_text(c['executed_k5_minus_k10'])} -> {judge(c['executed_k5_minus_k10'], +1)}. "
            "Average plan cost, "
            f"K = 1 minus K = 10: {_diff_text(c['plan_cost_k1_minus_k10'])} -> "
            f"{judge(c['plan_cost_k1_minus_k10'], +1)}. "
            "Route A: K = 1 "
            f"{c['routes_k1_vs_k10']['table'][0][0]}/"
            f"{rows['mppi_k1' + sfx]['summary']['episodes']}, "
            "K = 10 "
            f"{c['routes_k1_vs_k10']['table'][1][0]}/"
            f"{rows['m_mppi_k10' + sfx]['summary']['episodes']} "
            f"(Fisher p = {c['routes_k1_vs_k10']['p']:.3g})."
        )
        acc = ", ".join(
            f"K = {k} {fmt_ci(rows[key + sfx]['summary']['mean_acceptance'], '.1f', 100)} %"
            for k, key in ((1, "mppi_k1"), (5, "m_mppi_k5"), (10, "m_mppi_k10"))
        )
        out[f"acceptance_rises_with_k_{plan}"] = (
            f"Acceptance rising with K (plan = {plan}; the paper: 75 % -> 80 %): {acc}. K = 10 "
            "minus K = 1: "
            f"{_diff_text(c['acceptance_k10_minus_k1'], '.1f', 100)} points -> "
            f"{judge(c['acceptance_k10_minus_k1'], +1)}; "
            f"K = 5 minus K = 1: {_diff_text(c['acceptance_k5_minus_k1'], '.1f', 100)} points -> "
            f"{judge(c['acceptance_k5_minus_k1'], +1)}."
        )
        out[f"log_mppi_vs_mppi_{plan}"] = (
            f"Log-MPPI cheaper than MPPI, both K = 1 (plan = {plan}; the paper: 24.3 vs 26.14): "
            "executed cost Log-MPPI "
            f"minus MPPI {_diff_text(c['executed_log_minus_mppi'])} -> "
            f"{judge(c['executed_log_minus_mppi'], -1)}; average "
            f"plan cost {_diff_text(c['plan_cost_log_minus_mppi'])} -> "
            f"{judge(c['plan_cost_log_minus_mppi'], -1)}; route A "
            f"{c['routes_log_vs_mppi']['table'][0][0]} vs {c['routes_log_vs_mppi']['table'][1][0]} "
            "of "
            f"{rows['mppi_k1']['summary']['episodes']} (Fisher p = "
            f"{c['routes_log_vs_mppi']['p']:.3g})."
        )
    bm = comp["best_minus_mean"]
    out["best_vs_mean"] = (
        "Best-sample ablation minus mean plan, executed cost: "
        + "; ".join(
            f"{rows[k]['name']} {_diff_text(v)} "
            f"({_relabel(judge(v, -1), 'best cheaper', 'mean cheaper', 'no difference shown')})"
            for k, v in bm.items()
        )
        + "."
    )
    eb = comp["equal_budget"]
    out["equal_budget"] = (
        "Equal rollout budget (plan = mean): MPPI K = 1 with N = "
        f"{rows['mppi_k1_budget']['num_samples']} minus M-MPPI "
        f"K = 10 with N = {rows['m_mppi_k10']['num_samples']}, executed cost "
        f"{_diff_text(eb['executed_budget_minus_k10'])} "
        f"-> K = 10 cheaper at equal budget: {judge(eb['executed_budget_minus_k10'], +1)}; route A "
        f"{eb['routes_budget_vs_k10']['table'][0][0]} vs "
        f"{eb['routes_budget_vs_k10']['table'][1][0]} "
        f"(Fisher p = {eb['routes_budget_vs_k10']['p']:.3g}). Against K = 1 with N = "
        f"{rows['mppi_k1']['num_samples']}: "
        f"{_diff_text(eb['executed_budget_minus_k1'])}. Time per MPC step: "
        f"{fmt_ci(rows['mppi_k1_budget']['summary']['time_per_step_s'], '.1f', 1e3)} ms vs "
        f"{fmt_ci(rows['m_mppi_k10']['summary']['time_per_step_s'], '.1f', 1e3)} ms ({device})."
    )
    sr = comp["stopping_rule"]
    tol_verdict = _relabel(
        judge(sr["executed_tol_minus_k10"], +1),
        "a cost is paid",
        "cheaper with the rule",
        "no cost difference shown",
    )
    out["stopping_rule"] = (
        f"Stopping rule (plan = mean, tolerance {rows['m_mppi_k10_tol']['tolerance']:.4g} by the "
        "tolerance rule): "
        f"{fmt_ci(sr['iterations_tol'], '.2f')} iterations per MPC step instead of 10 "
        f"({100 * (1 - sr['iterations_tol']['mean'] / 10):.0f} % saved); executed cost with the "
        "rule minus without "
        f"{_diff_text(sr['executed_tol_minus_k10'])} "
        f"({tol_verdict}); "
        f"route A {sr['routes_tol_vs_k10']['table'][0][0]} vs "
        f"{sr['routes_tol_vs_k10']['table'][1][0]} "
        f"(Fisher p = {sr['routes_tol_vs_k10']['p']:.3g})."
    )
    return out


def plot(
    path: Path, panels: list[tuple[str, dict, MpcResult]], margin: float, goal_tolerance: float
) -> None:
    """The paper's fig:dubins: executed paths, blue where the state reached is safe, red where
    not."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    model, toml = scene.load_scene()
    car_radius = float(model.geom_size[model.geom("car_geom").id, 0])
    x0, y0, yaw0 = toml["start"]["qpos"]
    gx, gy, _ = toml["cost"]["qpos_target"]
    fig, axes = plt.subplots(
        1, len(panels), figsize=(6.0 * len(panels), 6.9), sharey=True, layout="constrained"
    )
    for ax, (name, episode, result) in zip(np.atleast_1d(axes), panels):
        for pillar, x, y, r in scene.pillars(model, toml["obstacles"]["prefixes"]):
            # Dashed: the pillar grown by the car's radius, which the car's centre must stay
            # outside.
            ax.add_patch(
                plt.Circle((x, y), r + car_radius, fill=False, ls="--", lw=0.7, color="0.6")
            )
            ax.add_patch(plt.Circle((x, y), r, color="0.45"))
            ax.annotate(
                pillar.removeprefix("pillar_"),
                (x, y),
                ha="center",
                va="center",
                fontsize=5.5,
                color="white",
            )
        ax.add_patch(
            plt.Circle((gx, gy), goal_tolerance, fill=False, ls=":", lw=1.0, color="tab:red")
        )
        first_plan = result.plan_body_pos[0]
        ax.plot(first_plan[:, 0], first_plan[:, 1], "-", color="0.35", lw=0.9, alpha=0.7)
        xy = result.body_pos[:, :2]
        safe = result.clearance >= margin  # clearance of states 1..S: segment i ends at state i + 1
        segments = np.stack([xy[:-1], xy[1:]], axis=1)
        ax.add_collection(
            LineCollection(
                segments,
                colors=np.where(
                    safe[:, None], [[0.12, 0.47, 0.71, 1.0]], [[0.84, 0.15, 0.16, 1.0]]
                ),
                lw=2.4,
            )
        )
        ax.plot(xy[1:, 0], xy[1:, 1], ".", color="k", ms=3)
        ax.plot(x0, y0, "o", color="tab:green", ms=9)
        ax.arrow(
            x0,
            y0,
            0.6 * np.cos(yaw0),
            0.6 * np.sin(yaw0),
            width=0.03,
            color="tab:green",
            length_includes_head=True,
        )
        ax.plot(gx, gy, "*", color="tab:red", ms=15)
        unsafe = int((~safe).sum())
        ax.set_title(
            f"{name}, seed {episode['seed']}: route {episode['route']}\n"
            f"executed cost {episode['executed_cost']:.1f}, {episode['steps']} steps, "
            f"{'goal reached' if episode['success'] else 'goal NOT reached'}, {unsafe} unsafe "
            "state(s)",
            fontsize=10,
        )
        ax.set(xlim=(-2.2, 8.2), ylim=(-1.5, 8.6), xlabel="x (m)", aspect="equal")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("y (m)")
    handles = [
        Line2D(
            [], [], color="tab:blue", lw=2.4, label=f"executed, safe (clearance >= {margin:g} m)"
        ),
        Line2D([], [], color="tab:red", lw=2.4, label="executed, unsafe (clearance < margin)"),
        Line2D([], [], color="0.35", lw=0.9, label="plan chosen at the first MPC step"),
        Line2D([], [], color="0.6", ls="--", lw=0.7, label="pillar grown by the car radius"),
        Line2D([], [], color="tab:red", ls=":", label=f"goal disk ({goal_tolerance:g} m): success"),
        Line2D([], [], color="tab:green", marker="o", ls="", label="start, heading +y"),
        Line2D([], [], color="tab:red", marker="*", ms=12, ls="", label="goal (6, 6)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(
        "Dubins car in clutter, closed loop (C MuJoCo plant): MPPI vs 10-step MPPI (plan = mean)",
        fontsize=11,
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)


def markdown(record: dict) -> str:
    s = record["settings"]
    mach = record["machine"]
    device = f"{mach['device']} ({mach['backend']}), host CPU {mach['cpu']}"
    lines = [
        "# Dubins car: the paper's Table 1 in this project's scene",
        "",
        f"Generated by `scripts/reproduce_dubins.py` on {record['date']}. Every number below comes "
        "from this run on "
        f"**{device}**, jax {mach['versions']['jax']}, mujoco {mach['versions']['mujoco']}. "
        "Closed-loop MPC with the C "
        f"MuJoCo plant, N = {s['num_samples']} antithetic samples (unless the row says otherwise), "
        f"T = {s['horizon']}, "
        f"unit step, at most {s['max_steps']} MPC steps, success inside {s['goal_tolerance']:g} m "
        "of the goal."
        + (" **Quick mode: a smoke test, the numbers mean nothing.**" if record["quick"] else ""),
        "",
        "## Rules, fixed before the run",
        "",
        f"1. **Tuning rule (sigma, tau).** {record['rules']['tuning']}",
        f"2. **Tolerance rule (stopping-rule row).** {record['rules']['tolerance']}",
        f"3. **Statistics.** {record['rules']['statistics']}",
        "4. **Plan.** `plan=mean`: the applied and reported plan is the family's mean after the "
        "last update (the paper's "
        'Algorithm 1; `plan_choice="mean"`). `plan=best`: the ablation `plan_choice="best"`, the '
        "cheaper of that mean "
        "and the best feasible sample seen. The table before this version always used `best`.",
        "",
    ]
    grid = record.get("grid")
    if grid is not None:
        lines += [
            f"## Tuning grid (MPPI K = 1, plan = mean, N = {grid['num_samples']}, tuning seeds "
            f"{grid['tuning_seeds'][0]}..{grid['tuning_seeds'][-1]}, {grid['machine']['device']})",
            "",
            "| sigma | tau | success [95 % Wilson] | executed cost [95 % t] | route A / B / other "
            "| acceptance % [95 % t] | collision episodes |",
            "|---|---|---|---|---|---|---|",
        ]
        for c in grid["cells"]:
            m = c["summary"]
            mark = (
                " **(chosen)**"
                if (c["sigma"], c["tau"]) == (grid["chosen"]["sigma"], grid["chosen"]["tau"])
                else ""
            )
            lines.append(
                f"| {c['sigma']:g}{mark} | {c['tau']:g} | {fmt_rate(m['success'])} | "
                f"{fmt_ci(m['executed_cost'])} | "
                f"{m['routes']['A']} / {m['routes']['B']} / {m['routes']['other']} | "
                f"{fmt_ci(m['mean_acceptance'], '.1f', 100)} | "
                f"{m['collision']['k']}/{m['collision']['n']} |"
            )
        lines += [
            "",
            f"Chosen by the rule: **sigma = {grid['chosen']['sigma']:g}, tau = "
            f"{grid['chosen']['tau']:g}**.",
            "",
        ]
    else:
        lines += [
            f"No grid in this run: sigma = {s['sigma']:g}, tau = {s['temperature']:g} given as "
            f"{s['hyper_source']}.",
            "",
        ]
    rows = record["methods"]
    lines += [
        f"## Table (seeds {record['seeds'][0]}..{record['seeds'][-1]}, sigma = {s['sigma']:g}, tau "
        f"= {s['temperature']:g}, {mach['device']})",
        "",
        "Cells: mean [95 % t-interval] over seeds; rates k/n (% [95 % Wilson]). Times are of this "
        "device.",
        "",
        "| method | plan | N | success | collision episodes | route A / B / other | executed cost "
        "| average plan cost | "
        "acceptance % | iterations / step | best-sample steps | ms per MPC step | episode s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows.values():
        m = row["summary"]
        lines.append(
            f"| {row['name']} | {row['plan_choice']} | {row['num_samples']} | "
            f"{fmt_rate(m['success'])} | {fmt_rate(m['collision'])} | "
            f"{m['routes']['A']} / {m['routes']['B']} / {m['routes']['other']} | "
            f"{fmt_ci(m['executed_cost'])} | "
            f"{fmt_ci(m['average_plan_cost'])} | {fmt_ci(m['mean_acceptance'], '.1f', 100)} | "
            f"{fmt_ci(m['mean_iterations'], '.2f')} | "
            f"{fmt_ci(m['best_sample_steps'], '.1f')} | {fmt_ci(m['time_per_step_s'], '.1f', 1e3)} "
            f"| {fmt_ci(m['wall_time_s'], '.2f')} |"
        )
    lines += [
        "",
        f"Stopping-rule row: tolerance = {record['tolerance']:.4g} (rule 2). Compile time (first "
        "episode of a row, "
        "not in the times above): "
        + ", ".join(
            f"{r['name']} [{r['plan_choice']}] {r['summary']['compile_time_s']:.1f} s"
            for r in rows.values()
        )
        + ".",
        "",
        "## Verdicts on the paper's claims (generated from the numbers)",
        "",
        *[f"- {text}" for text in record["verdicts"].values()],
        "",
        "## What the columns are",
        "",
        "- **success**: the goal disk reached within the step limit. **collision episodes**: "
        "episodes with an executed "
        f"state whose clearance (C MuJoCo `mj_geomDistance`) is below the margin ({s['margin']:g} "
        "m).",
        "- **route**: A through the gate between `pillar_spine_0` and `pillar_front_0`, B over the "
        "top of the spine "
        "(docs/dubins_scene.md; best open-loop costs 503 and 711).",
        "- **executed cost**: the task cost summed along the executed path; episodes stop in the "
        "goal disk, and a failed "
        "one runs all steps. **average plan cost** (the paper's \"average cost of the chosen "
        'trajectory"): the horizon cost '
        "of the applied plan at each MPC step, averaged over the episode. The paper's costs (24 to "
        "26) are on its own, "
        "unpublished scene and scale: compare orderings, not values.",
        "- **acceptance**: feasible fraction of the samples (no pillar contact, |w| <= 1.5 pi), "
        "averaged over a step's "
        "iterations and the episode's steps. **iterations / step**: inner updates per MPC step (K "
        "unless the stopping "
        "rule ends earlier). **best-sample steps**: MPC steps per episode whose applied plan was "
        "the best sample (0 "
        "under plan = mean).",
        "- **ms per MPC step, episode s**: wall time, compilation excluded, on the device named "
        "above (the plant is C "
        "MuJoCo on the host CPU). The paper's runtimes (16.8 to 47.8 s per episode) are of its own "
        "machine.",
    ]
    ln = record["log_mppi"]
    lines += [
        f"- **Log-MPPI**: the normal log-normal family with sigma_n = {ln['sigma_n']:g}, mu_ln = "
        f"{ln['mu_ln']:.4f}, "
        f"sigma_ln = {ln['sigma_ln']:g}: variance {ln['variance']:.3f}, equal to MPPI's sigma^2 = "
        f"{ln['gaussian_variance']:g}, "
        f"kurtosis {ln['kurtosis']:.2f} against the Gaussian's 3; the update is the MPPI weighted "
        "average of its samples.",
        "- The paper's Table 1 (its scene, its machine, 3 seeds): MPPI 16.8 s, 0.75, 26.14; "
        "Log-MPPI 17.1 s, 0.75, 24.3; "
        "M-MPPI K = 5 34.4 s, 0.79, 23.98; K = 10 47.8 s, 0.80, 23.85 (runtime, acceptance, "
        "average cost).",
        "",
        f"![executed trajectories]({record['figure']['file']})",
        "",
        f"`{record['figure']['file']}`: the executed paths of {record['figure']['methods'][0]} and "
        f"{record['figure']['methods'][1]}, plan = mean, seed {record['figure']['seed']}, blue "
        "where the state reached is "
        "safe (clearance >= margin), red where it is not; the thin grey line is the plan applied "
        "at the first MPC step.",
        "",
        f"Script runtime: {record['runtime_s']:.0f} s (grid "
        f"{record.get('grid_runtime_s') or 0:.0f} s).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:  # noqa: PLR0915 - the experiment, in order
    """Run the grid, choose sigma and tau by the rule, run the table, write the outputs."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="table seeds 0..S-1 (default 20)")
    parser.add_argument(
        "--tuning-seeds",
        type=int,
        default=20,
        help=f"grid seeds {TUNING_SEED0}..{TUNING_SEED0}+S-1 (default 20)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="2 seeds, 2 tuning seeds, 3 MPC steps, N = 64: a smoke test",
    )
    parser.add_argument(
        "--grid-only", action="store_true", help="run the grid and write dubins_grid.json only"
    )
    parser.add_argument(
        "--table-only",
        action="store_true",
        help="skip the grid: --sigma/--tau, or the choice of --grid-json",
    )
    parser.add_argument(
        "--grid-json",
        type=Path,
        help="a dubins_grid.json whose chosen cell (and grid) the table uses",
    )
    parser.add_argument("--sigma", type=float)
    parser.add_argument("--tau", type=float)
    parser.add_argument(
        "--out", type=Path, default=REPO / "docs", help="output folder (default docs/)"
    )
    parser.add_argument(
        "--results",
        type=Path,
        default=None,
        help="folder of the JSON (default: benchmarks/results/, or --out when --out is given)",
    )
    args = parser.parse_args(argv)
    num_seeds = QUICK["seeds"] if args.quick else args.seeds
    num_tuning = QUICK["tuning_seeds"] if args.quick else args.tuning_seeds
    if num_seeds < 1 or num_tuning < 1:
        parser.error("--seeds and --tuning-seeds must be >= 1")
    if args.table_only and args.grid_json is None and (args.sigma is None or args.tau is None):
        parser.error("--table-only needs --grid-json or both --sigma and --tau")
    if args.results is None:
        args.results = REPO / "benchmarks" / "results" if args.out == REPO / "docs" else args.out
    args.out.mkdir(parents=True, exist_ok=True)
    args.results.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    if args.quick:
        # A smoke test: compile fast (about ten planners are compiled); its numbers mean nothing
        # anyway.
        jax.config.update("jax_disable_most_optimizations", True)

    task = load_task("dubins_car")
    # The paper's closed loop: an infeasible mean stops the episode (on_infeasible = "stop"),
    # the rule of the published table (the default fallback is beside the paper's method).
    mpc_config = load_settings(
        task.source,
        plant="mujoco",
        max_steps=QUICK["max_steps"] if args.quick else None,
        on_infeasible="stop",
    ).mpc
    num_samples = (
        QUICK["num_samples"] if args.quick else load_settings(task.source).sampling.num_samples
    )
    centres = pillar_centres(task)
    print(f"device: {jax.devices()[0]}")

    grid, grid_planner = None, None
    if args.grid_json is not None:
        grid = json.loads(args.grid_json.read_text())
    elif not args.table_only:
        grid_planner, grid = run_grid(
            task,
            mpc_config,
            num_samples,
            list(range(TUNING_SEED0, TUNING_SEED0 + num_tuning)),
            centres,
        )
        (args.results / "dubins_grid.json").write_text(json.dumps(grid, indent=1) + "\n")
        for c in grid["cells"]:
            m = c["summary"]
            print(
                f"sigma {c['sigma']:g} tau {c['tau']:g}: success {fmt_rate(m['success'])}, "
                f"executed {fmt_ci(m['executed_cost'])}, routes {m['routes']}"
            )
        print(f"chosen: {grid['chosen']}")
        if args.grid_only:
            return grid
    if args.sigma is not None and args.tau is not None:
        sigma, tau, source = args.sigma, args.tau, "--sigma/--tau"
    else:
        sigma, tau, source = (
            grid["chosen"]["sigma"],
            grid["chosen"]["tau"],
            "the tuning rule's choice",
        )

    table_start = time.perf_counter()
    seeds = list(range(num_seeds))
    rows, figure_results, tolerance = run_table(
        task, mpc_config, num_samples, seeds, sigma, tau, centres, grid_planner
    )
    comp = comparisons(rows)
    figure_methods = ("mppi_k1", "m_mppi_k10")
    figure_file = "dubins_trajectories.png"
    plot(
        args.out / figure_file,
        [(rows[k]["name"], *figure_results[k]) for k in figure_methods],
        task.obstacles.margin,
        mpc_config.goal_tolerance,
    )
    machine = machine_info()
    config = load_settings(task.source, num_samples=num_samples)
    record = dict(
        description="The paper's Dubins car Table 1 (tab:dubins) and Figure 3 (fig:dubins), closed "
        "loop, this project's scene",
        task="dubins_car",
        quick=args.quick,
        seeds=seeds,
        rules=dict(tuning=TUNING_RULE, tolerance=TOLERANCE_RULE, statistics=STATISTICS_RULE),
        settings=dict(
            num_samples=num_samples,
            antithetic=config.sampling.antithetic,
            sigma=float(sigma),
            temperature=float(tau),
            hyper_source=source,
            step_size="mppi",
            horizon=task.horizon,
            max_steps=mpc_config.max_steps,
            goal_tolerance=mpc_config.goal_tolerance,
            plant=mpc_config.plant,
            margin=task.obstacles.margin,
            dtype=str(np.dtype(jnp.result_type(float))),
        ),
        tolerance=tolerance,
        log_mppi=log_mppi_parameters(task, sigma),
        grid=grid,
        grid_runtime_s=None if grid is None else grid["runtime_s"],
        definitions=dict(
            wall_time_s="episode wall time excluding compilation (MpcResult.wall_time), on "
            "machine.device",
            mean_acceptance="feasible fraction of samples, averaged over iterations and MPC steps",
            average_plan_cost="cost f0 of the applied plan at each MPC step over its horizon, "
            "averaged over MPC steps",
            executed_cost="task cost summed along the executed path",
            collided="an executed state with clearance below the margin",
            mean_iterations="inner iterations per MPC step, averaged over the episode",
            best_sample_steps="MPC steps whose applied plan was the best sample "
            "(plan_choice='best' only)",
            last_grad_norm="||grad F_hat||_P at each MPC step's last iteration",
            route="A: through the gate pillar_spine_0 / pillar_front_0; B: over the top of the "
            "spine",
            interval="t-interval (mean, std, lo, hi, n) for continuous metrics; Wilson (k, n, "
            "rate, lo, hi) for rates; 95 %",
        ),
        paper_table=dict(columns=["runtime_s", "acceptance", "average_cost"], rows=PAPER),
        methods=rows,
        comparisons=comp,
        figure=dict(
            file=figure_file,
            seed=seeds[0],
            plan_choice="mean",
            methods=[rows[k]["name"] for k in figure_methods],
        ),
        machine=machine,
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        load_average=list(os.getloadavg()),
        table_runtime_s=time.perf_counter() - table_start,
    )
    record["verdicts"] = verdicts(rows, comp, machine["device"])
    record["runtime_s"] = time.perf_counter() - started
    (args.results / "dubins_table.json").write_text(json.dumps(record, indent=1) + "\n")
    (args.out / "dubins_table.md").write_text(markdown(record))
    for row in rows.values():
        m = row["summary"]
        print(
            f"{row['name']} [{row['plan_choice']}]: success {fmt_rate(m['success'])}, executed "
            f"{fmt_ci(m['executed_cost'])}, "
            f"acc {fmt_ci(m['mean_acceptance'], '.1f', 100)}, it "
            f"{fmt_ci(m['mean_iterations'], '.2f')}, routes {m['routes']}"
        )
    for text in record["verdicts"].values():
        print(text)
    print(
        f"wrote {args.out / 'dubins_table.md'}, dubins_table.json, {figure_file} in "
        f"{record['runtime_s']:.0f} s"
    )
    return record


if __name__ == "__main__":
    main()
