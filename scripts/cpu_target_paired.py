"""The CPU target of docs/BENCHMARKS.md, measured in interleaved pairs on a noisy machine.

    python scripts/cpu_target_paired.py [--json benchmarks/results/cpu_target_paired.json] \
        [--pairs 7]

One sharded planner iteration (Dubins car, N = 1024, T = 20, one XLA host device per core, as
``mjx-mppi plan|mpc`` run on a CPU) against native ``mujoco.rollout`` of the same 1024
rollouts on all cores: each pair is the median of 10 chained iterations, then the median of
10 native calls, so both see the same machine load. Sets XLA_FLAGS itself (before JAX
starts) unless they already set the device count.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="write the pairs here")
    parser.add_argument("--pairs", type=int, default=7)
    args = parser.parse_args()
    # One XLA device per core, as the CLI does (before JAX starts; devices imports no JAX).
    from mjx_mppi.sim import _devices as devices

    devices.use_every_cpu_core()
    import jax
    import numpy as np

    from benchmarks.baselines import NativeRollout
    from benchmarks.baselines import sample_controls as _controls
    from benchmarks.machine import machine_info
    from mjx_mppi import Planner, load_settings, load_task

    task = load_task("dubins_car")
    config = load_settings(
        task.source,
        num_samples=1024,
        iterations=10,
        tolerance=0.0,
        step_size="mppi",
        shard_samples=jax.device_count() > 1,
    )
    planner = Planner(task, config)
    state, _ = planner.update(planner.init())
    jax.block_until_ready(state)
    native = NativeRollout(task)
    full = native.full_controls(np.asarray(_controls(task, 1024), np.float64))
    native.states(full)
    pairs = []
    try:
        for _ in range(args.pairs):
            iteration, rollout = [], []
            for _ in range(10):
                t = time.perf_counter()
                state, info = planner.update(state)
                jax.block_until_ready((state, info))
                iteration.append(time.perf_counter() - t)
            for _ in range(10):
                t = time.perf_counter()
                native.states(full)
                rollout.append(time.perf_counter() - t)
            pairs.append(
                {"iteration_s": float(np.median(iteration)), "native_s": float(np.median(rollout))}
            )
            print(
                f"iteration {pairs[-1]['iteration_s'] * 1e3:6.1f} ms   native "
                f"{pairs[-1]['native_s'] * 1e3:6.1f} ms",
                flush=True,
            )
    finally:
        native.close()
    ratios = [p["iteration_s"] / p["native_s"] for p in pairs]
    summary = {
        "machine": machine_info(),
        "devices": jax.device_count(),
        "shard_samples": config.execution.shard_samples,
        "native_threads": native.threads,
        "pairs": pairs,
        "median_ratio": float(np.median(ratios)),
        "min_ratio": float(min(ratios)),
        "max_ratio": float(max(ratios)),
    }
    print(
        f"iteration / native: median {summary['median_ratio']:.2f} (range "
        f"{summary['min_ratio']:.2f}-{summary['max_ratio']:.2f}) "
        f"on {summary['devices']} XLA devices, native on {native.threads} threads"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
