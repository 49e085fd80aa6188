"""Per-step controls against spline knots in closed loop: success, cost, time per step, compile.

Tasks: ``cartpole_swingup`` and ``dubins_car``, each with its own task file's settings (N, K,
sigma, tau, horizon, [mpc] goal and step limit; the C MuJoCo plant; the plan applied is the
MPPI mean). Variants, fixed before the run: per-step (one decision per control step, the
paper's and the default) and K = 4, 8, 16 knots with one interpolant for every K (default
``cubic``, Catmull-Rom; ``--spline``), the task's sigma used on the knots unchanged. Per task and
variant: one planner, one episode per seed 0..S-1; success with its 95 % Wilson interval, the
executed cost and the MPC steps of the successful episodes, the mean acceptance, ms per MPC
step (mean over all episodes, compilation excluded), the median ms of one ``Planner.step``
with the task's variants called in turn (``--rounds``; on a shared machine the paired number
to compare) and the compile time (the first episode's: compilation plus one warm-up step). The JSON
(``--out``) is rewritten after every variant, so an
interrupted run keeps what finished; the markdown table goes to ``--markdown`` and stdout.

    python scripts/spline_table.py [--tasks cartpole_swingup dubins_car] [--knots 4 8 16] \
        [--seeds 20]
    python scripts/spline_table.py --quick   # smoke test: 1 seed, 3 MPC steps, K = 4, N <= 64
    python scripts/spline_table.py --render benchmarks/results/spline_table.json  # the markdown
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

TASKS = ("cartpole_swingup", "dubins_car")


# --quick: at most this many samples and inner iterations per MPC step (the double integrator's
# task file plans with N = 1000 and 2000 iterations, some 40 s per MPC step on a 2-core CPU).
QUICK_LIMITS = {"num_samples": 64, "iterations": 2}


def run_variant(
    name: str,
    knots: int | None,
    spline: str,
    seeds: int,
    max_steps: int | None,
    quick: bool = False,
):
    """Every seed's episode of one task with one parametrisation, summarised; (row, planner)."""
    from benchmarks.stats import wilson
    from mjx_mppi import Planner, load_settings, load_task, run_mpc

    task = load_task(name)
    config = load_settings(task.source, knots=knots, spline=spline if knots is not None else "zero")
    if quick:
        config = config.replace(
            **{k: min(config.planner_options()[k], v) for k, v in QUICK_LIMITS.items()}
        )
    planner = Planner(task, config)
    mpc = load_settings(task.source, max_steps=max_steps).mpc
    load_before, episodes = os.getloadavg()[0], []
    for seed in range(seeds):
        result = run_mpc(planner, mpc, seed=seed)
        episodes.append({"seed": seed, **result.metrics()})
        print(
            f"  {name} knots={knots} seed {seed}: success={result.success} steps={result.steps} "
            f"cost={result.executed_cost:.1f} {1e3 * result.wall_time / max(result.steps, 1):.1f} "
            "ms/step",
            flush=True,
        )
    wins = [e for e in episodes if e["success"]]
    interval = wilson(len(wins), seeds)
    low, high = interval["lo"], interval["hi"]

    def mean(values):
        return float(np.mean(values)) if len(values) else math.nan

    return {
        "task": name,
        "knots": knots,
        "spline": config.sampling.spline if knots is not None else "per-step",
        "decisions": planner.control_map.num_knots * task.nu,
        "horizon": task.horizon,
        "overshoot": planner.control_map.overshoot,
        "num_samples": config.sampling.num_samples,
        "iterations": config.sampling.iterations,
        "sigma": config.algorithm.sigma,
        "seeds": seeds,
        "successes": len(wins),
        "success_ci95": [low, high],
        "executed_cost_successful": mean([e["executed_cost"] for e in wins]),
        "steps_successful": mean([e["steps"] for e in wins]),
        "acceptance": mean([e["mean_acceptance"] for e in episodes]),
        "ms_per_step": 1e3 * mean([e["time_per_step_s"] for e in episodes]),
        "compile_s": float(episodes[0]["compile_time_s"]),
        "load_average": [load_before, os.getloadavg()[0]],
        "episodes": episodes,
    }, planner


def interleaved_step_ms(planners: list, rounds: int) -> list[float]:
    """Median ms of one compiled ``Planner.step`` from the task's start, per planner, calling the
    planners in turn in every round, so that a load change on a shared machine hits them alike."""
    import jax

    states = [planner.init() for planner in planners]
    times = [[] for _ in planners]
    for _ in range(rounds):
        for planner, state, out in zip(planners, states, times):
            start = time.perf_counter()
            jax.block_until_ready(
                planner.step(state, np.asarray(state.qpos0), np.asarray(state.qvel0))
            )
            out.append(time.perf_counter() - start)
    return [1e3 * float(np.median(t)) for t in times]


def table(rows: list[dict], device: str) -> str:
    """The markdown table of ``rows``."""
    lines = [
        f"Device: {device}. C MuJoCo plant, the MPPI mean applied, each task file's N, K and "
        "sigma. Success: "
        "goal reached, 95 % Wilson interval; cost and steps over the successful episodes.",
        "",
        "| task | controls | decisions | success | 95 % CI | executed cost | MPC steps | "
        "acceptance | ms / MPC step | "
        "ms / step, interleaved | compile s | load avg |",
        "| --- | --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        low, high = r["success_ci95"]
        controls = "per-step" if r["knots"] is None else f"{r['knots']} knots, {r['spline']}"
        lines.append(
            f"| {r['task']} | {controls} | {r['decisions']} | {r['successes']}/{r['seeds']} | "
            f"[{low:.2f}, {high:.2f}] | {r['executed_cost_successful']:.1f} | "
            f"{r['steps_successful']:.1f} | "
            f"{100 * r['acceptance']:.1f}% | {r['ms_per_step']:.1f} | "
            f"{r['step_ms_interleaved']:.1f} | "
            f"{r['compile_s']:.1f} | "
            f"{r['load_average'][0]:.1f}-{r['load_average'][1]:.1f} |"
        )
    return "\n".join(lines)


def paired(rows: list[dict]) -> list[dict]:
    """Each knot row against its task's per-step row, seed by seed over the seeds where both
    reached the goal: the mean difference (knots - per-step) of the executed cost and of the
    MPC steps, with 95 % t-intervals."""
    from benchmarks.stats import difference_verdict, t_interval

    base = {r["task"]: r for r in rows if r["knots"] is None}
    out = []
    for r in rows:
        if r["knots"] is None or r["task"] not in base:
            continue
        pairs = [
            (e, b)
            for e, b in zip(r["episodes"], base[r["task"]]["episodes"])
            if e["success"] and b["success"]
        ]
        out.append(
            {
                "task": r["task"],
                "knots": r["knots"],
                "spline": r["spline"],
                "seeds": len(pairs),
                "cost": t_interval([e["executed_cost"] - b["executed_cost"] for e, b in pairs]),
                "steps": t_interval([e["steps"] - b["steps"] for e, b in pairs]),
            }
        )
    for p in out:
        p["verdict"] = {
            metric: difference_verdict(p[metric], f"{word} with knots", f"{other} with knots")
            for metric, word, other in (("cost", "cheaper", "dearer"), ("steps", "sooner", "later"))
        }
    return out


def paired_table(pairs: list[dict]) -> str:
    """The markdown table of ``paired``."""

    def cell(t):
        return (
            f"{t['mean']:+.1f} [{t['lo']:+.1f}, {t['hi']:+.1f}]"
            if t["lo"] is not None
            else f"{t['mean']:+.1f}"
        )

    lines = [
        "Paired by seed against per-step, over the seeds where both reached the goal (knots - "
        "per-step, "
        "mean [95 % t-interval]):",
        "",
        "| task | controls | seeds | executed cost | MPC steps | verdict (from the intervals) |",
        "| --- | --- | ---: | ---: | ---: | --- |",
    ]
    lines += [
        f"| {p['task']} | {p['knots']} knots, {p['spline']} | {p['seeds']} | {cell(p['cost'])} | "
        f"{cell(p['steps'])} | cost: {p['verdict']['cost']}; steps: {p['verdict']['steps']} |"
        for p in pairs
    ]
    return "\n".join(lines)


def write(
    path: str, machine: dict, spline: str, rows: list[dict], wall_s: float, quick: bool = False
) -> None:
    """The JSON record so far (rewritten after every variant: an interrupted run keeps what
    finished)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(
        json.dumps(
            {
                "machine": machine,
                "spline_rule": spline,
                "quick": quick,
                "rows": rows,
                "wall_s": wall_s,
            },
            indent=2,
        )
        + "\n"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument(
        "--knots", nargs="+", type=int, default=[4, 8, 16], help="knot counts beside per-step"
    )
    parser.add_argument(
        "--spline", default="cubic", choices=["zero", "linear", "cubic"], help="the one interpolant"
    )
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument(
        "--rounds", type=int, default=30, help="rounds of the interleaved planner-step timing"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke test: 1 seed, 3 MPC steps, 4 knots, 2 rounds, N <= 64, 2 iterations; "
        "writes --out/--markdown only where given (not docs/)",
    )
    parser.add_argument(
        "--out", default=None, help="JSON record (default benchmarks/results/spline_table.json)"
    )
    parser.add_argument(
        "--markdown", default=None, help="markdown tables (default docs/spline_table.md)"
    )
    parser.add_argument(
        "--render", metavar="JSON", help="write the markdown of an earlier run's JSON; run nothing"
    )
    args = parser.parse_args()
    if args.quick:  # a smoke test's numbers mean nothing: never over the published table
        args.out = args.out or os.devnull
        args.markdown = args.markdown or os.devnull
    args.out = args.out or str(ROOT / "benchmarks" / "results" / "spline_table.json")
    args.markdown = args.markdown or str(ROOT / "docs" / "spline_table.md")
    if args.render:
        record = json.loads(Path(args.render).read_text())
        return publish(record["rows"], record["machine"], args.markdown)
    from benchmarks.machine import machine_info

    seeds, max_steps, knot_counts, rounds = (
        (1, 3, [4], 2) if args.quick else (args.seeds, None, args.knots, args.rounds)
    )
    machine = machine_info()
    rows, start = [], time.perf_counter()
    for name in args.tasks:
        planners = []
        for knots in [None, *knot_counts]:
            row, planner = run_variant(name, knots, args.spline, seeds, max_steps, args.quick)
            rows.append({**row, "step_ms_interleaved": math.nan})
            planners.append(planner)
            write(args.out, machine, args.spline, rows, time.perf_counter() - start, args.quick)
        for row, ms in zip(rows[-len(planners) :], interleaved_step_ms(planners, rounds)):
            row["step_ms_interleaved"] = ms
        write(args.out, machine, args.spline, rows, time.perf_counter() - start, args.quick)
    publish(rows, machine, args.markdown)


def publish(rows: list[dict], machine: dict, markdown: str) -> None:
    """The markdown tables of ``rows`` to ``markdown`` and stdout."""
    from benchmarks.machine import device_label

    text = table(rows, device_label(machine)) + "\n\n" + paired_table(paired(rows))
    Path(markdown).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
