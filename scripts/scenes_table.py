"""The bundled scenes' closed-loop table: success, collisions, steps, time per MPC step.

For each scene, the task file's own settings ([planner], [mpc]: chosen by the rule in
docs/scenes.md before this table was run), one planner, and one closed-loop episode per seed
on the C MuJoCo plant; the plan applied is the MPPI mean (Algorithm 1). Reports per scene:
N, K, T, success over the seeds with a 95 % Wilson interval, collisions, MPC steps (mean over
the successful episodes), ms per MPC step (mean over all episodes, without compilation) and the
compile time of the first episode. Writes JSON (``--out``) and prints a markdown table; names
the machine (CPU model or GPU).

    python scripts/scenes_table.py [--scenes arm_reach cartpole_swingup pusher] [--seeds 10]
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

from benchmarks.stats import wilson  # noqa: E402

SCENES = ("arm_reach", "cartpole_swingup", "pusher")


def run_scene(name: str, seeds: int, plant: str) -> dict:
    """Every seed's episode of one bundled scene, summarised."""
    from mjx_mppi import load_settings, load_task, run_mpc

    task, settings = load_task(name), load_settings(name, plant=plant)
    planner = settings.planner(task)
    config = settings.mpc
    episodes = []
    for seed in range(seeds):
        result = run_mpc(planner, config, seed=seed)
        episodes.append({"seed": seed, **result.metrics()})
        print(
            f"  {name} seed {seed}: success={result.success} steps={result.steps} "
            f"collisions={result.collisions} ({result.reason})",
            flush=True,
        )
    wins = [e for e in episodes if e["success"]]
    interval = wilson(len(wins), seeds)
    low, high = interval["lo"], interval["hi"]
    return {
        "scene": name,
        "num_samples": planner.sampling.num_samples,
        "iterations": planner.sampling.iterations,
        "horizon": task.horizon,
        "plant": plant,
        "seeds": seeds,
        "successes": len(wins),
        "success_ci95": [low, high],
        "collisions": int(sum(e["collisions"] for e in episodes)),
        "mean_steps_successful": float(np.mean([e["steps"] for e in wins])) if wins else math.nan,
        "ms_per_step": 1e3 * float(np.mean([e["time_per_step_s"] for e in episodes])),
        "compile_s": float(episodes[0]["compile_time_s"]),
        "episodes": episodes,
    }


def table(rows: list[dict], device: str) -> str:
    """The markdown table of ``rows``."""
    lines = [
        f"Device: {device}. Plan applied: the MPPI mean. Success: goal reached, 95 % Wilson "
        "interval.",
        "",
        "| scene | N | K | T | success | 95 % CI | collisions | steps (successful) | ms / MPC step "
        "| compile s |",
        "| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        low, high = r["success_ci95"]
        lines.append(
            f"| {r['scene']} | {r['num_samples']} | {r['iterations']} | {r['horizon']} | "
            f"{r['successes']}/{r['seeds']} | [{low:.2f}, {high:.2f}] | {r['collisions']} | "
            f"{r['mean_steps_successful']:.1f} | {r['ms_per_step']:.1f} | {r['compile_s']:.1f} |"
        )
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENES))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--plant", default="mujoco", choices=["mujoco", "mjx"])
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "scenes.json"))
    args = parser.parse_args()
    from benchmarks.machine import device_label, machine_info

    machine = machine_info()
    device = device_label(machine)
    rows = [run_scene(name, args.seeds, args.plant) for name in args.scenes]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"machine": machine, "rows": rows}, indent=2) + "\n")
    print(table(rows, device))


if __name__ == "__main__":
    main()
