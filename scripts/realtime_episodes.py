"""Real-time control against the synchronous loop: the bundled cart-pole swing-up and Dubins car.

Rule, fixed before the run: each task file as bundled (its [planner] and [mpc] tables: N, K,
sigma, tau, the goal, the hold, the step limit), seeds 0..19, three arms on the C MuJoCo plant:

- ``sync``: the synchronous loop (``run_mpc``): the plant waits while each step plans, so the
  plan always starts from the state it was planned from (no delay, not real time);
- ``realtime``: ``MpcConfig(realtime=True)``: the plant runs in wall-clock time, one MJCF
  timestep per timestep of wall time, the planner replanning beside it (``AsyncPlanner``) and
  the delay compensated (the plan made from the state predicted for the time it takes effect);
- ``realtime_uncompensated``: the same with ``compensate_delay=False``.

Reported per arm: the success rate (the task's goal, with its hold) with its 95 % Wilson
interval, and means with 95 % bootstrap intervals of the executed cost, the replanning rate,
the delay from a state to the plan using it (mean and 95th percentile per episode), the time
per replan and the plant steps that ran late. One planner per task (compiled once per arm),
``shard_samples`` off (one XLA device). A real-time episode measures the machine it runs on:
run it alone.

    python scripts/realtime_episodes.py                       # both tasks, 20 seeds
    python scripts/realtime_episodes.py --tasks dubins_car --seeds 3 --out /tmp/rt
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

from benchmarks.machine import device_label, machine_info  # noqa: E402
from benchmarks.stats import mean_interval, wilson  # noqa: E402

ARMS = ("sync", "realtime", "realtime_uncompensated")
RESULTS = ROOT / "benchmarks" / "results"


def episode_row(episode, seed: int) -> dict:
    """What one episode reports."""
    m = episode.metrics()
    row = dict(
        seed=seed,
        success=bool(m["success"]),
        reason=m["reason"],
        steps=m["steps"],
        executed_cost=m["executed_cost"],
        held_from=m["held_from"],
        time_per_step_ms=1e3 * m["time_per_step_s"],
    )
    if "realtime_stats" in m:
        row.update(m["realtime_stats"])
    return row


def run_arm(task_name: str, arm: str, seeds: range, log) -> dict:
    """Every seed of one arm on one task."""
    from mjx_mppi import Planner, load_settings, load_task, run_mpc

    task, settings = load_task(task_name), load_settings(task_name)
    planner = Planner(task, settings)
    config = dataclasses.replace(
        settings.mpc,
        realtime=arm != "sync",
        compensate_delay=arm == "realtime",
    )
    rows = []
    for seed in seeds:
        started = time.perf_counter()
        row = episode_row(run_mpc(planner, config, seed=seed), seed)
        rows.append(row)
        log(
            f"{task_name:18s} {arm:24s} seed {seed:2d}: "
            f"{'success' if row['success'] else 'FAILED '} in {row['steps']:3d} steps, "
            f"cost {row['executed_cost']:10.1f}"
            + (
                f", {row['replan_rate_hz']:.1f} Hz, delay {row['delay_ms_mean']:.0f} ms"
                if "replan_rate_hz" in row
                else ""
            )
            + f" ({time.perf_counter() - started:.1f} s)"
        )
    return dict(
        task=task_name,
        arm=arm,
        control_rate_hz=1.0 / planner.control_period_s,
        settings=dict(
            num_samples=settings.sampling.num_samples,
            iterations=settings.sampling.iterations,
            max_steps=settings.mpc.max_steps,
            hold_steps=settings.mpc.hold_steps,
        ),
        episodes=rows,
        summary=summarize(rows),
    )


def summarize(rows: list[dict]) -> dict:
    """Success with its Wilson interval; means with bootstrap intervals."""
    out = dict(success=wilson(sum(r["success"] for r in rows), len(rows)))
    for key in (
        "executed_cost",
        "time_per_step_ms",
        "replan_rate_hz",
        "delay_ms_mean",
        "delay_ms_p95",
        "planning_ms_mean",
        "plant_late_steps",
    ):
        values = [r[key] for r in rows if r.get(key) is not None]
        if values:
            out[key] = mean_interval(values)
    return out


def _cell(entry: dict | None, digits: int = 1) -> str:
    if entry is None or entry.get("mean") is None:
        return "-"
    if entry.get("lo") is None:
        return f"{entry['mean']:.{digits}f}"
    return f"{entry['mean']:.{digits}f} [{entry['lo']:.{digits}f}, {entry['hi']:.{digits}f}]"


def table(results: dict) -> str:
    """The markdown table of a run."""
    lines = [
        f"Machine: {device_label(results['machine'])}, {results['machine']['date']}; seeds "
        f"{results['seeds'][0]}..{results['seeds'][-1]}; means with 95 % intervals (success: "
        "Wilson; the rest: bootstrap over episodes).",
        "",
        "| task | arm | success | executed cost | replan rate (Hz) | delay mean (ms) | "
        "delay p95 (ms) | ms per replan | late plant steps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["runs"]:
        s = r["summary"]
        win = s["success"]
        lines.append(
            f"| {r['task']} ({r['control_rate_hz']:.0f} Hz control) | {r['arm']} | "
            f"{win['k']}/{win['n']} [{win['lo']:.2f}, {win['hi']:.2f}] | "
            f"{_cell(s.get('executed_cost'))} | {_cell(s.get('replan_rate_hz'))} | "
            f"{_cell(s.get('delay_ms_mean'))} | {_cell(s.get('delay_ms_p95'))} | "
            f"{_cell(s.get('planning_ms_mean') or s.get('time_per_step_ms'))} | "
            f"{_cell(s.get('plant_late_steps'))} |"
        )
    lines.append("")
    lines.append(
        "sync: ms per replan is the synchronous step's time (the plant waits for it); its "
        "replanning rate and delay do not apply (the plant is paused while it plans)."
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["cartpole_swingup", "dubins_car"])
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS))
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    seeds = range(args.seeds)
    results = dict(machine=machine_info(), seeds=list(seeds), runs=[])
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.tasks:
        for arm in args.arms:
            results["runs"].append(run_arm(name, arm, seeds, lambda line: print(line, flush=True)))
            # Written after every arm: a run cut short keeps the arms it finished.
            path = args.out / "realtime_episodes.json"
            path.write_text(json.dumps(results, indent=1, default=str))
    text = table(results)
    (args.out / "realtime_episodes.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
