"""Time per closed-loop MPC step of the Dubins car, for comparing two checkouts on one machine.

    PYTHONPATH=OLD_CHECKOUT python /tmp/mpc_step_compare.py old.json
    PYTHONPATH=NEW_CHECKOUT python /tmp/mpc_step_compare.py new.json

Copy the script out of the checkout first: Python puts a script's own folder first on
sys.path, ahead of PYTHONPATH, so running it from inside one checkout imports that one.

For K in {1, 10} and each plant (C MuJoCo by default; ``--plants mujoco,mjx``), three episodes
(seeds 0-2) of N = 1024 samples; writes the median milliseconds per MPC step (episode wall time
over steps, compilation excluded), the compile time of each episode and the steps, and prints
which ``mjx_mppi`` it imported. benchmarks/results/mpc_step_h100.json holds the run that
measured the
one-call MPC step (commit e0d61b9 against 6ddad54, one H100).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import mjx_mppi
from mjx_mppi import Planner, load_settings, load_task, run_mpc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("json", help="write the results here")
    parser.add_argument(
        "--plants", default="mujoco", help="comma-separated plants: mujoco, mjx (default: mujoco)"
    )
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    print(mjx_mppi.__file__)
    task = load_task("dubins_car")
    out = {"mjx_mppi": mjx_mppi.__file__}
    for k in (1, 10):
        planner = Planner(task, load_settings(task.source, num_samples=1024, iterations=k))
        for plant in args.plants.split(","):
            episodes = [
                run_mpc(planner, load_settings(task.source, plant=plant).mpc, seed=s)
                for s in range(args.seeds)
            ]
            out[f"K={k} {plant}"] = row = {
                "ms_per_step": float(np.median([1e3 * e.wall_time / e.steps for e in episodes])),
                "compile_s": [round(e.compile_time, 1) for e in episodes],
                "steps": [e.steps for e in episodes],
            }
            print(k, plant, row, flush=True)
    with open(args.json, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
