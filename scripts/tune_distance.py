"""The weight of arm_reach's soft clearance term (``[[cost.distance]] rods``), by a rule fixed
before the run.

Rule: everything else as the task file sets it (N = 256, K = 1, sigma 0.3, the mean applied,
on_infeasible = "best_feasible", the C MuJoCo plant); margin 0.05 m (twice the thickest link's
radius); weight from the grid {0 (no term), 1e2, 1e3, 1e4, 1e5} on tuning seeds 100..104,
disjoint from the table's seeds 0..19. The winner has the most successes; ties go to the
fewer MPC steps over the successful episodes. The weight and margin are run-time parameters,
so one compiled planner runs the whole grid. Writes the whole grid as JSON and prints a table.

    python scripts/tune_distance.py [--seeds 5] [--out benchmarks/results/scenes/distance_grid.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

WEIGHTS = (0.0, 1e2, 1e3, 1e4, 1e5)
FIRST_SEED = 100


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument(
        "--out", default=str(ROOT / "benchmarks" / "results" / "scenes" / "distance_grid.json")
    )
    args = parser.parse_args()
    from benchmarks.machine import device_label, machine_info
    from mjx_mppi import load_settings, load_task, run_mpc

    task, settings = load_task("arm_reach"), load_settings("arm_reach")
    planner = settings.planner(task)
    cells = []
    for weight in WEIGHTS:
        episodes = []
        for seed in range(FIRST_SEED, FIRST_SEED + args.seeds):
            result = run_mpc(
                planner, settings.mpc, seed=seed, params={"distance.rods.weight": weight}
            )
            episodes.append({"seed": seed, **result.metrics()})
            print(
                f"  weight {weight:g} seed {seed}: {result.success} ({result.reason})", flush=True
            )
        wins = [e for e in episodes if e["success"]]
        cells.append(
            {
                "weight": weight,
                "successes": len(wins),
                "mean_steps_successful": float(np.mean([e["steps"] for e in wins]))
                if wins
                else math.nan,
                "fallback_steps": int(sum(e["fallback_steps"] for e in episodes)),
                "episodes": episodes,
            }
        )
    best = max(
        cells, key=lambda c: (c["successes"], -np.nan_to_num(c["mean_steps_successful"], nan=1e9))
    )
    machine = machine_info()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(
        json.dumps(
            {"machine": machine, "rule": __doc__, "cells": cells, "winner": best["weight"]},
            indent=2,
        )
        + "\n"
    )
    print(f"Device: {device_label(machine)}; seeds {FIRST_SEED}..{FIRST_SEED + args.seeds - 1}")
    print("| weight | successes | steps (successful) | fallback steps |")
    print("| ---: | ---: | ---: | ---: |")
    for c in cells:
        print(
            f"| {c['weight']:g} | {c['successes']}/{args.seeds} | "
            f"{c['mean_steps_successful']:.1f} | {c['fallback_steps']} |"
        )
    print(f"winner: weight {best['weight']:g}")


if __name__ == "__main__":
    main()
