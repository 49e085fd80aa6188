"""Reproduce the paper's Dubins car table (section 6.2, tab:dubins) and figure (fig:dubins).

Closed-loop MPC on this project's cluttered Dubins scene (``load_task("dubins_car")``,
docs/dubins_scene.md) with the task file's planner settings (N = 1024 antithetic samples,
sigma = 1.5, tau = 10, unit step, mean initialised at zero and shifted one step between MPC
steps) and its MPC settings (at most 50 steps, success inside the 2 m disk around the goal),
the plant being C MuJoCo (``plant="mujoco"``). Four methods, as in the paper's table:

- MPPI (K = 1): one update per MPC step, the Gaussian family.
- Log-MPPI (K = 1): one update per MPC step, Log-MPPI's normal log-normal noise
  (``LogNormalMixtureFamily``). Its variance is matched to MPPI's: ``sigma_n = 1.5``,
  ``mu_ln = -sigma_ln^2`` (so ``E[l^2] = 1`` and ``Var(n l) = 1.5^2``, exactly MPPI's), and
  ``sigma_ln = 0.222``, the log-normal spread that the authors' code (log-MPPI_ros) derives
  from its default noise (``std_n = 0.046``: ``sigma_ln = sqrt(e^v (e^v - 1))``, v = 0.046).
  Only ``sigma_n e^mu_ln`` and ``sigma_ln`` shape the NLN law, so this is the authors'
  noise distribution rescaled to MPPI's variance; its tails are heavier (kurtosis 3.65, not 3).
- M-MPPI (K = 5) and (K = 10): Algorithm 1 with K updates per MPC step (no early stop).

Every method runs the same seeds (``--seeds N``: 0..N-1, default 3 as in the paper). Reported
per episode, then as mean, sample std (ddof = 1) and min/max over seeds:

- runtime: wall time of the episode excluding compilation (``MpcResult.wall_time``), and per
  MPC step. Compile time is that of the method's first episode (``run_mpc`` compiles the
  planner before its timed loop; later seeds reuse the compiled planner, so their
  ``compile_time`` is one untimed warm-up plan only and is recorded but not summarised).
- sample acceptance: the fraction of feasible samples (no pillar contact, |w| <= 1.5 pi),
  averaged over the K iterations of a step and then over the episode's steps.
- average plan cost ("average cost of the chosen trajectory"): at every MPC step the cost
  f0 of the plan the planner chose (the final mean, or the best feasible sample if cheaper),
  over its 20-step horizon from the current state; averaged over the episode's MPC steps.
- executed cost: the task cost summed along the executed path (states 1..S, controls 0..S-1).
  Episodes stop when the goal disk is entered, so a longer route both costs more per state
  and runs more steps.
- success (goal disk reached) and collisions (executed states with clearance < margin = 0,
  C MuJoCo ``mj_geomDistance``).
- route: "A" if the executed path passes between ``pillar_spine_0`` and ``pillar_front_0``
  (the narrow gate), "B" if it passes over the top of the spine (between ``pillar_spine_3``
  and y = +inf), else "other" (docs/dubins_scene.md describes the routes).

A sampling diagnostic (skipped by ``--quick``) draws 64 first batches (N samples around the
zero mean, where every episode starts) from each K = 1 family and counts those holding a
feasible route-A sample; the verdicts use it, with Fisher's exact test on the route counts, to
say why the costs order as they do.

Outputs (``--out``, default docs/): dubins_table.md (table and generated verdicts),
dubins_table.json (everything, with machine, versions and date) and dubins_trajectories.png
(the paper's figure: the executed paths of K = 1 and K = 10 for the first seed, segments blue
where the state reached is safe, clearance >= margin, and red where it is not).
The full run takes about 2.5 minutes on two CPU cores. ``--quick`` (1 seed, 3 MPC steps,
N = 64) is a smoke test of the pipeline; its numbers mean nothing.
Usage: ``python scripts/reproduce_dubins.py [--seeds 3] [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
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
from mjx_mppi.families import LogNormalMixtureFamily
from mjx_mppi import MpcConfig, MpcResult, run_mpc
from mjx_mppi import Planner, PlannerConfig
from mjx_mppi import make_rollout
from mjx_mppi import load_task

REPO = Path(__file__).resolve().parents[1]
# Log-MPPI's log-normal spread (see the module docstring): the authors' default, variance-matched.
LOG_MPPI_SIGMA_LN = 0.222
QUICK = dict(seeds=1, max_steps=3, num_samples=64)
# Sampling diagnostic (skipped by --quick): first batches drawn from the zero mean, per K = 1 family.
FIRST_BATCH_SEEDS = 64
# The paper's Table 1, for the verdicts: runtime (s), acceptance (fraction), average cost.
PAPER = {
    "mppi_k1": (16.8, 0.75, 26.14),
    "log_mppi_k1": (17.1, 0.75, 24.3),
    "m_mppi_k5": (34.4, 0.79, 23.98),
    "m_mppi_k10": (47.8, 0.80, 23.85),
}
SUMMARISED = ("wall_time_s", "time_per_step_s", "mean_acceptance", "average_plan_cost", "executed_cost", "steps", "collisions", "min_clearance")


@dataclasses.dataclass(frozen=True)
class Method:
    """One row of the table: K updates per MPC step with the Gaussian or the NLN family."""

    key: str
    name: str
    iterations: int
    log_mppi: bool = False


METHODS = (
    Method("mppi_k1", "MPPI (K = 1)", 1),
    Method("log_mppi_k1", "Log-MPPI (K = 1)", 1, log_mppi=True),
    Method("m_mppi_k5", "M-MPPI (K = 5)", 5),
    Method("m_mppi_k10", "M-MPPI (K = 10)", 10),
)


def make_planner(task, method: Method, num_samples: int | None) -> Planner:
    """The task file's planner with K = ``method.iterations`` (and the NLN family for Log-MPPI)."""
    config = PlannerConfig.for_task(task, iterations=method.iterations, num_samples=num_samples, step_size="mppi")
    family = None
    if method.log_mppi:
        family = LogNormalMixtureFamily.with_variance(config.sigma, LOG_MPPI_SIGMA_LN, task.horizon, task.nu, config.antithetic)
    return Planner(task, config, family=family)


def log_mppi_parameters(task) -> dict:
    """The Log-MPPI row's NLN parameters, its variance against MPPI's and its kurtosis."""
    config = PlannerConfig.for_task(task)
    family = make_planner(task, METHODS[1], None).init().family
    return dict(
        sigma_n=float(family.sigma_n[0, 0]),
        mu_ln=float(family.mu_ln[0, 0]),
        sigma_ln=float(family.sigma_ln[0, 0]),
        variance=float(family.covariance(None)[0, 0]),
        gaussian_variance=float(config.sigma) ** 2,
        kurtosis=3.0 * float(np.exp(4 * LOG_MPPI_SIGMA_LN**2)),
    )


def _crosses(path: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the polyline ``path`` (S+1, 2) crosses the segment a-b."""
    p, q = path[:-1], path[1:]

    def side(o, x, y):
        return np.sign((x[..., 0] - o[..., 0]) * (y[..., 1] - o[..., 1]) - (x[..., 1] - o[..., 1]) * (y[..., 0] - o[..., 0]))

    return bool(np.any((side(p, q, a) != side(p, q, b)) & (side(a, b, p) != side(a, b, q))))


def route_of(path: np.ndarray, centres: dict[str, np.ndarray]) -> str:
    """"A" through the gate spine_0 / front_0, "B" over the top of the spine, else "other"."""
    if _crosses(path, centres["spine_0"], centres["front_0"]):
        return "A"
    top = centres["spine_3"]
    if _crosses(path, top, top + np.array([0.0, 1e3])):
        return "B"
    return "other"


def pillar_centres(task) -> dict[str, np.ndarray]:
    _, toml = scene.load_scene()
    return {name.removeprefix("pillar_"): np.array([x, y]) for name, x, y, _ in scene.pillars(task.mj_model, toml["obstacles"]["prefixes"])}


def episode_record(seed: int, result: MpcResult, centres) -> dict:
    """The episode's metrics, its route and its executed (x, y) path."""
    path = result.body_pos[:, :2]
    return dict(seed=seed, route=route_of(path, centres), **result.metrics(), path=np.round(path, 4).tolist())


def first_batch_route_a(task, families: dict, num_samples: int, num_seeds: int) -> dict:
    """How often one batch drawn around the zero mean (every episode's first plan starts there)
    holds a feasible route-A sample, per family: the chance that a single update can see the gate.

    Keys ``jax.random.key(seed)`` for seed in 0..num_seeds-1, so the batches are not the episodes' own.
    """
    rollout = jax.jit(make_rollout(task).batched)
    centres = pillar_centres(task)
    mean = np.zeros((task.horizon, task.nu), jnp.result_type(float))
    out = {}
    for key, family in families.items():
        hits, acceptance = 0, []
        for seed in range(num_seeds):
            result = rollout(family.sample(mean, jax.random.key(seed), num_samples), task.qpos0, task.qvel0)
            feasible = np.asarray(result.feasible)
            paths = np.asarray(result.body_pos)[feasible, :, :2]
            hits += any(route_of(path, centres) == "A" for path in paths)
            acceptance.append(float(feasible.mean()))
        out[key] = dict(batches_with_route_a=hits / num_seeds, acceptance=float(np.mean(acceptance)), seeds=num_seeds, num_samples=num_samples)
    return out


def spread(values) -> dict:
    """Mean, sample std (ddof = 1; None for one seed), min and max."""
    values = np.asarray(values, np.float64)
    return dict(
        mean=float(values.mean()),
        std=float(values.std(ddof=1)) if len(values) > 1 else None,
        min=float(values.min()),
        max=float(values.max()),
    )


def summarise(episodes: list[dict]) -> dict:
    summary = {name: spread([e[name] for e in episodes]) for name in SUMMARISED}
    summary["compile_time_s"] = episodes[0]["compile_time_s"]
    summary["successes"] = sum(e["success"] for e in episodes)
    summary["collisions_total"] = sum(e["collisions"] for e in episodes)
    summary["routes"] = {r: sum(e["route"] == r for e in episodes) for r in ("A", "B", "other")}
    summary["episodes"] = len(episodes)
    return summary


def _pm(s: dict, fmt: str, scale: float = 1.0) -> str:
    """'mean ± std [min, max]' of a spread."""
    mean, lo, hi = (s[k] * scale for k in ("mean", "min", "max"))
    std = "" if s["std"] is None else f" ± {s['std'] * scale:{fmt}}"
    return f"{mean:{fmt}}{std} [{lo:{fmt}}, {hi:{fmt}}]"


def ordering_verdict(rows: dict[str, dict], metric: str, label: str) -> str:
    """Is K = 10 the cheapest and K = 1 (MPPI) the dearest on the means of ``metric``, and how
    robust is that over seeds? If not, which method breaks it and on how many route-B episodes."""
    means = {k: rows[k]["summary"][metric]["mean"] for k in rows}
    names = {k: rows[k]["name"] for k in rows}
    route_b = {k: rows[k]["summary"]["routes"]["B"] for k in rows}
    n = rows["mppi_k1"]["summary"]["episodes"]
    order = sorted(means, key=means.get)
    cheapest_ok, dearest_ok = order[0] == "m_mppi_k10", order[-1] == "mppi_k1"
    verdict = "holds" if cheapest_ok and dearest_ok else "holds in part" if cheapest_ok or dearest_ok else "does NOT hold"
    text = (
        f"{label}: the paper's ordering (K = 10 cheapest, K = 1 dearest) {verdict} on the means over {n} seed(s): "
        + " < ".join(f"{names[k]} {means[k]:.1f}" for k in order)
        + "."
    )
    for ok, k, role in ((cheapest_ok, order[0], "cheaper than M-MPPI (K = 10)"), (dearest_ok, order[-1], "dearer than MPPI (K = 1)")):
        if not ok:
            other = "m_mppi_k10" if role.startswith("cheaper") else "mppi_k1"
            text += (
                f" {names[k]} is {role}: it took route B in {route_b[k]} of {n} episodes, "
                f"{names[other]} in {route_b[other]}."
            )
    gaussian = [means[k] for k in ("mppi_k1", "m_mppi_k5", "m_mppi_k10")]
    falls = gaussian[0] >= gaussian[1] >= gaussian[2]
    text += f" Among the Gaussian-family methods the cost {'falls' if falls else 'does not fall monotonically'} with K (K = 1, 5, 10: {', '.join(f'{g:.1f}' for g in gaussian)})."
    k1, k10 = rows["mppi_k1"]["episodes"], rows["m_mppi_k10"]["episodes"]
    paired = [a[metric] - b[metric] for a, b in zip(k1, k10)]
    worst_k10, best_k1 = max(e[metric] for e in k10), min(e[metric] for e in k1)
    text += f" Per seed, K = 1 minus K = 10 is {', '.join(f'{d:+.1f}' for d in paired)} (K = 1 dearer at {sum(d > 0 for d in paired)} of {n}); "
    if worst_k10 < best_k1:
        text += f"every K = 10 episode ({worst_k10:.1f} at worst) is cheaper than every K = 1 episode ({best_k1:.1f} at best)."
    else:
        text += (
            f"the seed ranges overlap (K = 10 worst {worst_k10:.1f}, K = 1 best {best_k1:.1f}): the gap between the means "
            "comes from the route-B episodes, not from a uniform margin."
        )
    return text


def route_verdict(rows: dict[str, dict], first_batch: dict | None) -> str:
    """Why the costs order as they do: they are bimodal by route, and route counts over a few
    seeds are noisy (Fisher's exact test on the route-B counts against MPPI, K = 1)."""
    parts = []
    for row in rows.values():
        by_route = {r: [e["executed_cost"] for e in row["episodes"] if e["route"] == r] for r in ("A", "B", "other")}
        text = ", ".join(f"route {r} {len(c)}x (executed cost {np.mean(c):.0f})" for r, c in by_route.items() if c)
        parts.append(f"{row['name']}: {text}")
    text = (
        "Costs are bimodal by route (docs/dubins_scene.md: route A through the narrow gate, best open-loop cost 503; "
        "route B around the spine, 711), so each method's mean is set mostly by how many of its episodes took route B: "
        + "; ".join(parts)
        + "."
    )
    base = rows["mppi_k1"]["summary"]
    pvalues = {}
    for k in ("log_mppi_k1", "m_mppi_k10"):
        other = rows[k]["summary"]
        table = [[base["routes"]["B"], base["episodes"] - base["routes"]["B"]], [other["routes"]["B"], other["episodes"] - other["routes"]["B"]]]
        pvalues[k] = float(fisher_exact(table).pvalue)
    text += " Fisher's exact test on the route-B counts against MPPI (K = 1): " + ", ".join(
        f"{rows[k]['name']} p = {p:.2f}" for k, p in pvalues.items()
    )
    if all(p > 0.05 for p in pvalues.values()):
        text += "; neither difference is significant at 5%: this few seeds cannot tell the methods' route choices apart (more can: `--seeds`)."
    else:
        text += "; " + ", ".join(rows[k]["name"] for k, p in pvalues.items() if p <= 0.05) + " differs at 5%."
    if first_batch:
        rates = ", ".join(
            f"{rows[k]['name']} {100 * v['batches_with_route_a']:.0f}%" for k, v in first_batch.items()
        )
        any_entry = next(iter(first_batch.values()))
        text += (
            f" A single batch of {any_entry['num_samples']} samples around the zero mean, where every episode starts, holds a "
            f"feasible route-A sample in {rates} of {any_entry['seeds']} seeds: one update rarely sees the gate whichever "
            "the family, while K = 10 updates move the mean toward it (docs/dubins_scene.md)."
        )
    return text


def runtime_verdict(rows: dict[str, dict], load: dict) -> str:
    step = {k: rows[k]["summary"]["time_per_step_s"]["mean"] for k in rows}
    episode = {k: rows[k]["summary"]["wall_time_s"]["mean"] for k in rows}
    fastest = min(episode, key=episode.get)
    text = (
        f"Runtime: {rows[fastest]['name']} has the shortest episodes. Per MPC step K = 5 costs "
        f"{step['m_mppi_k5'] / step['mppi_k1']:.1f}x and K = 10 {step['m_mppi_k10'] / step['mppi_k1']:.1f}x K = 1 "
        f"({step['mppi_k1']:.3f}, {step['m_mppi_k5']:.3f}, {step['m_mppi_k10']:.3f} s); per episode K = 10 costs "
        f"{episode['m_mppi_k10'] / episode['mppi_k1']:.1f}x K = 1 ({episode['m_mppi_k10']:.1f} s against "
        f"{episode['mppi_k1']:.1f} s), against the paper's {PAPER['m_mppi_k10'][0] / PAPER['mppi_k1'][0]:.1f}x "
        "(47.8 s / 16.8 s on its machine). Here almost all of a step is its K rollout batches."
    )
    busiest = max(load["start"][0], load["end"][0])
    # This script alone keeps the load near 1-2 (XLA runs on every core); more is other work.
    if busiest > load["cpu_count"] + 1:
        text += (
            f" Other work shared the machine during this run (1-minute load average up to {busiest:.1f} on "
            f"{load['cpu_count']} cores), so the absolute times are inflated and noisy."
        )
    return text


def acceptance_verdict(rows: dict[str, dict]) -> str:
    acc = {k: rows[k]["summary"]["mean_acceptance"]["mean"] for k in rows}
    increasing = acc["mppi_k1"] <= acc["m_mppi_k5"] <= acc["m_mppi_k10"]
    text = ", ".join(f"{rows[k]['name']} {100 * acc[k]:.1f}%" for k in rows)
    return (
        f"Sample acceptance: {text}. The paper's acceptance rises with K (75% to 80%); here it "
        + ("also rises with K." if increasing else "does not rise with K.")
        + " It is averaged over each step's K iterations, and later iterations sample around a mean that already "
        "passes close to pillars (docs/dubins_scene.md, open loop from the start: 38% at the first iteration, 8% at the tenth)."
    )


def verdicts(rows: dict[str, dict], load: dict, first_batch: dict | None) -> dict[str, str]:
    return dict(
        average_plan_cost=ordering_verdict(rows, "average_plan_cost", "Average plan cost"),
        executed_cost=ordering_verdict(rows, "executed_cost", "Executed cost"),
        routes=route_verdict(rows, first_batch),
        runtime=runtime_verdict(rows, load),
        acceptance=acceptance_verdict(rows),
    )


def plot(path: Path, panels: list[tuple[str, dict, MpcResult]], margin: float, goal_tolerance: float) -> None:
    """The paper's fig:dubins: executed paths, blue where the state reached is safe, red where not."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    model, toml = scene.load_scene()
    car_radius = float(model.geom_size[model.geom("car_geom").id, 0])
    x0, y0, yaw0 = toml["start"]["qpos"]
    gx, gy, _ = toml["cost"]["qpos_target"]
    fig, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 6.9), sharey=True, layout="constrained")
    for ax, (name, episode, result) in zip(np.atleast_1d(axes), panels):
        for pillar, x, y, r in scene.pillars(model, toml["obstacles"]["prefixes"]):
            # Dashed: the pillar grown by the car's radius, which the car's centre must stay outside.
            ax.add_patch(plt.Circle((x, y), r + car_radius, fill=False, ls="--", lw=0.7, color="0.6"))
            ax.add_patch(plt.Circle((x, y), r, color="0.45"))
            ax.annotate(pillar.removeprefix("pillar_"), (x, y), ha="center", va="center", fontsize=5.5, color="white")
        ax.add_patch(plt.Circle((gx, gy), goal_tolerance, fill=False, ls=":", lw=1.0, color="tab:red"))
        first_plan = result.plan_body_pos[0]
        ax.plot(first_plan[:, 0], first_plan[:, 1], "-", color="0.35", lw=0.9, alpha=0.7)
        xy = result.body_pos[:, :2]
        safe = result.clearance >= margin  # clearance of states 1..S: segment i ends at state i + 1
        segments = np.stack([xy[:-1], xy[1:]], axis=1)
        ax.add_collection(LineCollection(segments, colors=np.where(safe[:, None], [[0.12, 0.47, 0.71, 1.0]], [[0.84, 0.15, 0.16, 1.0]]), lw=2.4))
        ax.plot(xy[1:, 0], xy[1:, 1], ".", color="k", ms=3)
        ax.plot(x0, y0, "o", color="tab:green", ms=9)
        ax.arrow(x0, y0, 0.6 * np.cos(yaw0), 0.6 * np.sin(yaw0), width=0.03, color="tab:green", length_includes_head=True)
        ax.plot(gx, gy, "*", color="tab:red", ms=15)
        unsafe = int((~safe).sum())
        ax.set_title(
            f"{name}, seed {episode['seed']}: route {episode['route']}\n"
            f"executed cost {episode['executed_cost']:.1f}, {episode['steps']} steps, "
            f"{'goal reached' if episode['success'] else 'goal NOT reached'}, {unsafe} unsafe state(s)",
            fontsize=10,
        )
        ax.set(xlim=(-2.2, 8.2), ylim=(-1.5, 8.6), xlabel="x (m)", aspect="equal")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("y (m)")
    handles = [
        Line2D([], [], color="tab:blue", lw=2.4, label=f"executed, safe (clearance >= {margin:g} m)"),
        Line2D([], [], color="tab:red", lw=2.4, label="executed, unsafe (clearance < margin)"),
        Line2D([], [], color="0.35", lw=0.9, label="plan chosen at the first MPC step"),
        Line2D([], [], color="0.6", ls="--", lw=0.7, label="pillar grown by the car radius"),
        Line2D([], [], color="tab:red", ls=":", label=f"goal disk ({goal_tolerance:g} m): success"),
        Line2D([], [], color="tab:green", marker="o", ls="", label="start, heading +y"),
        Line2D([], [], color="tab:red", marker="*", ms=12, ls="", label="goal (6, 6)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("Dubins car in clutter, closed loop (C MuJoCo plant): MPPI vs 10-step MPPI", fontsize=11)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def markdown(record: dict) -> str:
    rows = record["methods"]
    s = record["settings"]
    ln = record["log_mppi"]
    lines = [
        "# Dubins car: the paper's Table 1 in this project's scene",
        "",
        f"Generated by `scripts/reproduce_dubins.py` on {record['date']} ({record['machine']['cpu']}, "
        f"{record['machine']['cpu_cores']} cores, jax {record['machine']['versions']['jax']}, "
        f"mujoco {record['machine']['versions']['mujoco']}). Closed-loop MPC with the C MuJoCo plant, "
        f"seeds {record['seeds']}, N = {s['num_samples']} antithetic samples, sigma = {s['sigma']:g}, tau = {s['temperature']:g}, "
        f"T = {s['horizon']}, unit step, at most {s['max_steps']} MPC steps, success inside {s['goal_tolerance']:g} m of the goal."
        + (" **Quick mode: a smoke test, the numbers mean nothing.**" if record["quick"] else ""),
        "",
        "Each cell: mean ± sample std [min, max] over seeds.",
        "",
        "| method | runtime per episode (s) | compile (s) | time per MPC step (s) | sample acceptance (%) | average plan cost | executed cost | success | collisions | route A / B |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows.values():
        m = row["summary"]
        lines.append(
            f"| {row['name']} | {_pm(m['wall_time_s'], '.2f')} | {m['compile_time_s']:.1f} | {_pm(m['time_per_step_s'], '.3f')} | "
            f"{_pm(m['mean_acceptance'], '.1f', 100)} | {_pm(m['average_plan_cost'], '.1f')} | {_pm(m['executed_cost'], '.1f')} | "
            f"{m['successes']}/{m['episodes']} | {m['collisions_total']} | {m['routes']['A']} / {m['routes']['B']} |"
        )
    lines += [
        "",
        "## Verdicts (generated from the numbers)",
        "",
        *[f"- {text}" for text in record["verdicts"].values()],
        "",
        "## What the columns are",
        "",
        "- **runtime per episode**: wall time of the closed-loop episode, compilation excluded; episodes end when the car "
        "enters the goal disk, so their lengths differ (see time per MPC step). **compile**: the method's first episode's "
        "compile time (later seeds reuse the compiled planner).",
        "- **sample acceptance**: feasible fraction of the N samples (no pillar contact, |w| <= 1.5 pi), averaged over a "
        "step's K iterations and the episode's steps.",
        "- **average plan cost** (the paper's \"average cost of the chosen trajectory\"): the cost f0 over the 20-step "
        "horizon of the plan chosen at each MPC step (final mean, or the best feasible sample if cheaper), from the "
        "current state, averaged over the episode's MPC steps. **executed cost**: the task cost summed along the executed "
        "path. The paper's costs (about 24 to 26) are on an unpublished scene and scale; compare orderings, not values.",
        "- **collisions**: executed states whose clearance (C MuJoCo `mj_geomDistance`) is below the margin "
        f"({s['margin']:g} m). **route**: A through the gate between `pillar_spine_0` and `pillar_front_0`, B over the top of the spine.",
        f"- **Log-MPPI**: the normal log-normal family with sigma_n = {ln['sigma_n']:g}, mu_ln = {ln['mu_ln']:.4f}, "
        f"sigma_ln = {ln['sigma_ln']:g}: variance {ln['variance']:.3f}, equal to MPPI's sigma^2 = {ln['gaussian_variance']:g} "
        f"(mu_ln = -sigma_ln^2 makes E[l^2] = 1), kurtosis {ln['kurtosis']:.2f} against the Gaussian's 3. sigma_ln is the "
        "spread that the authors' code derives from its default noise; the update is the MPPI weighted average of the "
        "NLN samples (the moment-matched Gaussian score, `LogNormalMixtureFamily`).",
        "- The paper's Table 1 (its scene, its machine): MPPI 16.8 s, 0.75, 26.14; Log-MPPI 17.1 s, 0.75, 24.3; "
        "M-MPPI K = 5 34.4 s, 0.79, 23.98; K = 10 47.8 s, 0.80, 23.85 (runtime, acceptance, average cost), averaged over 3 seeds.",
        "",
        f"![executed trajectories]({record['figure']['file']})",
        "",
        f"`{record['figure']['file']}`: the executed paths of {record['figure']['methods'][0]} and "
        f"{record['figure']['methods'][1]} for seed {record['figure']['seed']}, blue where the state reached is safe "
        "(clearance >= margin), red where it is not; the thin grey line is the plan chosen at the first MPC step.",
        "",
        f"Script runtime: {record['runtime_s']:.0f} s.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    """Run every method on every seed, write the table, JSON and figure, and return the record."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per method (default 3, as in the paper)")
    parser.add_argument("--quick", action="store_true", help="1 seed, 3 MPC steps, N = 64: a smoke test")
    parser.add_argument("--out", type=Path, default=REPO / "docs", help="output folder (default docs/)")
    args = parser.parse_args(argv)
    num_seeds = QUICK["seeds"] if args.quick else args.seeds
    if num_seeds < 1:
        parser.error(f"--seeds must be >= 1, got {num_seeds}")
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    load_start = list(os.getloadavg())  # other work on the machine inflates the timings: recorded

    task = load_task("dubins_car")
    mpc_config = MpcConfig.for_task(task, plant="mujoco", max_steps=QUICK["max_steps"] if args.quick else None)
    num_samples = QUICK["num_samples"] if args.quick else None
    margin = task.obstacles.margin
    centres = pillar_centres(task)
    seeds = list(range(num_seeds))
    figure_seed = seeds[0]
    rows, figure_results = {}, {}
    with tqdm(total=len(METHODS) * len(seeds), desc="episodes", unit="ep") as bar:
        for method in METHODS:
            planner = make_planner(task, method, num_samples)
            episodes = []
            for seed in seeds:
                bar.set_postfix_str(f"{method.name}, seed {seed}")
                result = run_mpc(planner, mpc_config, seed=seed)
                episodes.append(episode_record(seed, result, centres))
                if seed == figure_seed:
                    figure_results[method.key] = (episodes[-1], result)
                bar.update()
            rows[method.key] = dict(
                name=method.name,
                iterations=method.iterations,
                family="normal log-normal (Log-MPPI)" if method.log_mppi else "Gaussian",
                episodes=episodes,
                summary=summarise(episodes),
            )

    first_batch = None
    if not args.quick:
        print("sampling diagnostic: first batches around the zero mean")
        families = {m.key: make_planner(task, m, num_samples).init().family for m in METHODS if m.iterations == 1}
        first_batch = first_batch_route_a(task, families, PlannerConfig.for_task(task).num_samples, FIRST_BATCH_SEEDS)
    figure_methods = ("mppi_k1", "m_mppi_k10")
    figure_file = "dubins_trajectories.png"
    plot(
        args.out / figure_file,
        [(rows[k]["name"], *figure_results[k]) for k in figure_methods],
        margin,
        mpc_config.goal_tolerance,
    )
    config = PlannerConfig.for_task(task, num_samples=num_samples)
    record = dict(
        description="The paper's Dubins car Table 1 (tab:dubins) and Figure 3 (fig:dubins), closed loop, this project's scene",
        task="dubins_car",
        quick=args.quick,
        seeds=seeds,
        settings=dict(
            num_samples=config.num_samples,
            antithetic=config.antithetic,
            sigma=float(config.sigma),
            temperature=config.temperature,
            step_size="mppi",
            horizon=task.horizon,
            max_steps=mpc_config.max_steps,
            goal_tolerance=mpc_config.goal_tolerance,
            plant=mpc_config.plant,
            margin=margin,
            dtype=str(np.dtype(jnp.result_type(float))),
        ),
        log_mppi=log_mppi_parameters(task),
        definitions=dict(
            wall_time_s="episode wall time excluding compilation (MpcResult.wall_time)",
            compile_time_s="first episode's compile time (later seeds reuse the compiled planner)",
            mean_acceptance="feasible fraction of samples, averaged over iterations and MPC steps",
            average_plan_cost="cost f0 of the plan chosen at each MPC step over its horizon, averaged over MPC steps",
            executed_cost="task cost summed along the executed path",
            collisions="executed states with clearance below the margin",
            route="A: through the gate pillar_spine_0 / pillar_front_0; B: over the top of the spine",
            spread="mean, sample std (ddof = 1, null for one seed), min, max over seeds",
        ),
        paper_table=dict(columns=["runtime_s", "acceptance", "average_cost"], rows=PAPER),
        methods=rows,
        first_batch_route_a=first_batch,
        figure=dict(file=figure_file, seed=figure_seed, methods=[rows[k]["name"] for k in figure_methods]),
        machine=machine_info(),
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    )
    load = dict(start=load_start, end=list(os.getloadavg()), cpu_count=os.cpu_count())
    record["load_average"] = load
    record["verdicts"] = verdicts(rows, load, first_batch)
    record["runtime_s"] = time.perf_counter() - started
    (args.out / "dubins_table.json").write_text(json.dumps(record, indent=2) + "\n")
    (args.out / "dubins_table.md").write_text(markdown(record))
    for text in record["verdicts"].values():
        print(text)
    print(f"wrote {args.out / 'dubins_table.md'}, dubins_table.json, {figure_file} in {record['runtime_s']:.0f} s")
    return record


if __name__ == "__main__":
    main()
