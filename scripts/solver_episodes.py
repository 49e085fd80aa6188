"""Closed-loop episodes of a bundled task with its ``[planner.model]`` settings against the MJCF
as written: the check that a planning-model solver setting keeps a task's results.

    python scripts/solver_episodes.py cartpole_swingup --seeds 20 \\
        --out benchmarks/results/solver_cartpole_episodes.json

For each seed, ``run_mpc`` on the C MuJoCo plant with the task file's settings, once with the
task as loaded and once with ``planning_options`` emptied (the MJCF's own solver settings); an
episode is "identical" when the executed qpos are bitwise equal step for step. docs/BENCHMARKS.md
("Solver settings of the planning model") says why this runs beside the rollout comparison of
``scripts/bench.py --sections solver``: on the pusher a setting with the same states on 256
random rollouts still changed the episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from mjx_mppi import Planner, load_settings, load_task


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("task", help="a bundled task or task file with [planner.model]")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", help="write the JSON here")
    args = parser.parse_args()
    task, settings = load_task(args.task), load_settings(args.task)
    if not task.planning_options:
        parser.error(f"{args.task} sets no [planner.model]: nothing to compare")
    written = dataclasses.replace(task, planning_options={})
    planners = Planner(written, settings), Planner(task, settings)
    rows = []
    for seed in range(args.seeds):
        a, b = (run_one(p, settings, seed) for p in planners)
        identical = a.qpos.shape == b.qpos.shape and bool(np.array_equal(a.qpos, b.qpos))
        rows.append(
            {
                "seed": seed,
                "identical": identical,
                "steps": [len(a.qpos) - 1, len(b.qpos) - 1],
                "success": [bool(a.success), bool(b.success)],
            }
        )
        print(rows[-1], flush=True)
    out = {
        "task": args.task,
        "planning_options": dict(task.planning_options),
        "identical": sum(r["identical"] for r in rows),
        "seeds": args.seeds,
        "rows": rows,
    }
    print(json.dumps({k: v for k, v in out.items() if k != "rows"}))
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1))
    return 0


def run_one(planner, settings, seed):
    """One episode's result, its executed qpos as a numpy array."""
    from mjx_mppi import run_mpc

    result = run_mpc(planner, settings.mpc, seed=seed)
    return result._replace(qpos=np.asarray(result.qpos))


if __name__ == "__main__":
    sys.exit(main())
