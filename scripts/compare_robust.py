"""The robust planner against the nominal one on held-out model variants (issue 16, item 4).

Scene and rule, fixed before any result was seen (also at the top of docs/robust.md):

- Scene: the bundled Dubins car (``load_task("dubins_car")``, docs/dubins_scene.md), every
  pillar shifted independently and uniformly by up to +-0.15 m in x and in y
  (``[[randomize.position]] prefix = "pillar_"``): about the route A gate's clearance a side
  (0.18 m), small against the corridors. The obstacles' true positions are unknown to the
  planners; the plant is C MuJoCo on one held-out variant per seed.
- Arms, each with the task file's planner settings unchanged (N = 1024 antithetic samples,
  K = 1, sigma = 2, tau = 1, unit step, the mean applied) and its MPC settings (at most 50
  steps, goal disk 2 m):
  1. ``nominal``: the task as bundled, planning against the nominal pillar positions;
  2. ``nominal+margin``: the same with ``obstacles.margin = 0.15`` (a clearance equal to the
     largest per-axis shift: the simple alternative to robust planning);
  3. ``robust-mean``: R = 8 variants drawn from seed 0, risk ``mean``, a sample feasible only
     if it is clear of the pillars in all 8;
  4. ``robust-worst``: the same 8 variants, risk ``worst``.
- Held-out test: seed s = 0..S-1 (``--seeds``, default 20) draws the plant's variant from
  randomisation seed 1000 + s (never the planners' seed 0) and seeds the planner's sampling
  with s; every arm meets the same plant at the same seed.
- Outcome per episode: ``reached`` (the goal disk within 50 steps), ``collided`` (an executed
  state with clearance below 0 in the plant's own geometry, C MuJoCo ``mj_geomDistance``),
  ``success`` = reached and never collided; ``stopped`` = ended because no sample was feasible.
  Rates: k/n with the 95 % Wilson score interval; continuous metrics (executed cost of the
  successful episodes, time per MPC step): mean and 95 % Student t-interval over seeds.

Writes ``--out`` (default benchmarks/results/robust_compare.json) after every episode, so a run
cut short
keeps what finished; ``--table`` prints the markdown table of a JSON file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import machine_info
from benchmarks.stats import mean_interval, wilson
from mjx_mppi import Planner, load_settings, load_task, run_mpc
from mjx_mppi.tasks import _randomize as randomize

SHIFT = 0.15
RANDOMIZE = {
    "variants": 8,
    "seed": 0,
    "risk": "mean",
    "position": [dict(prefix="pillar_", lower=[-SHIFT, -SHIFT, 0.0], upper=[SHIFT, SHIFT, 0.0])],
}
ARMS = ("nominal", "nominal+margin", "robust-mean", "robust-worst")
HELD_OUT_SEED = 1000


def arm_task(arm: str, nominal, variants: int):
    """The task each arm plans with (the robust arms with R = ``variants``)."""
    if arm == "nominal":
        return nominal
    if arm == "nominal+margin":
        spec = nominal.obstacles
        return dataclasses.replace(nominal, obstacles=spec._replace(margin=SHIFT))
    spec = randomize.parse(
        nominal.mj_model,
        {**RANDOMIZE, "risk": arm.split("-")[1], "variants": variants},
        "compare_robust",
    )
    return dataclasses.replace(nominal, randomization=spec)


def episode(planner: Planner, plant, seed: int) -> dict:
    """One closed-loop episode of ``planner`` on the C MuJoCo ``plant``; its outcome."""
    task = planner.task
    # on_infeasible = "stop": the rule the published table ran under (it counts those stops).
    config = load_settings(task.source, on_infeasible="stop").mpc
    result = run_mpc(planner, config, seed=seed, plant_model=plant)
    clearance = np.asarray(
        result.clearance
    )  # the plant's own geometry; a margin changes only the planner
    collided = bool(np.any(clearance < 0.0))
    reached = bool(result.success)
    return dict(
        seed=seed,
        reached=reached,
        collided=collided,
        success=reached and not collided,
        stopped=result.reason.startswith("no feasible plan"),
        steps=result.steps,
        reason=result.reason,
        executed_cost=float(result.executed_cost),
        min_clearance=float(np.min(clearance)) if result.steps else None,
        time_per_step_s=result.wall_time / max(result.steps, 1),
        compile_time_s=result.compile_time,
    )


def summarise(episodes: list[dict]) -> dict:
    """Rates with Wilson intervals, costs and times with bootstrap intervals of the mean."""
    n = len(episodes)
    out = {
        k: wilson(sum(e[k] for e in episodes), n)
        for k in ("success", "reached", "collided", "stopped")
    }
    out["executed_cost_successes"] = mean_interval(
        [e["executed_cost"] for e in episodes if e["success"]]
    )
    out["time_per_step_s"] = mean_interval([e["time_per_step_s"] for e in episodes])
    out["episodes"] = n
    return out


def run(args) -> None:
    nominal = load_task("dubins_car")
    spec = randomize.parse(nominal.mj_model, RANDOMIZE, "compare_robust")
    record = {
        "machine": machine_info(),
        "randomize": {**RANDOMIZE, "variants": args.variants},
        "shift_m": SHIFT,
        "held_out_seed": HELD_OUT_SEED,
        "arms": {},
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    out = Path(args.out)
    for arm in args.arms:
        task = arm_task(arm, nominal, args.variants)
        config = load_settings(
            task.source, **({"num_samples": args.num_samples} if args.num_samples else {})
        )
        planner = Planner(task, config)
        episodes = []
        for seed in range(args.seeds):
            plant = randomize.variant_models(
                nominal.mj_model, spec, seed=HELD_OUT_SEED + seed, variants=1
            ).models[0]
            episodes.append(episode(planner, plant, seed))
            record["arms"][arm] = {
                "num_samples": config.sampling.num_samples,
                "episodes": episodes,
                "summary": summarise(episodes),
            }
            out.write_text(json.dumps(record, indent=1, default=float))
            e = episodes[-1]
            print(
                f"{arm:15s} seed {seed:2d}: success {e['success']} reached {e['reached']} collided "
                f"{e['collided']} "
                f"steps {e['steps']} {e['time_per_step_s'] * 1e3:.0f} ms/step",
                flush=True,
            )


def table(path: str) -> str:
    """The markdown table of a JSON file written by ``run``."""
    record = json.loads(Path(path).read_text())
    rate = lambda s: f"{s['k']}/{s['n']} ({s['rate']:.0%}) [{s['lo']:.0%}, {s['hi']:.0%}]"
    ci = lambda s: "-" if s["lo"] is None else f"{s['mean']:.1f} [{s['lo']:.1f}, {s['hi']:.1f}]"
    rows = [
        "| arm | success (reached, no collision) | reached | collided | stopped (no feasible plan) "
        "| "
        "executed cost of successes | ms per MPC step |",
        "|---|---|---|---|---|---|---|",
    ]
    for arm, entry in record["arms"].items():
        s = entry["summary"]
        t = s["time_per_step_s"]
        rows.append(
            f"| {arm} | {rate(s['success'])} | {rate(s['reached'])} | {rate(s['collided'])} | "
            f"{rate(s['stopped'])} | {ci(s['executed_cost_successes'])} | {t['mean'] * 1e3:.0f} |"
        )
    return "\n".join(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    parser.add_argument(
        "--num-samples", type=int, default=None, help="override N (smoke tests only)"
    )
    parser.add_argument(
        "--variants", type=int, default=RANDOMIZE["variants"], help="R of the robust arms"
    )
    parser.add_argument("--out", default="benchmarks/results/robust_compare.json")
    parser.add_argument(
        "--table", default=None, help="print the markdown table of this JSON file and exit"
    )
    args = parser.parse_args(argv)
    if args.table:
        print(table(args.table))
        return 0
    run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
