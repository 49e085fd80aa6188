"""What tracing costs: compiled memory of one batched rollout with and without traced objects.

A rollout records only what the task's cost reads (``Task.trace``). This script compiles the
same rollout (the arm scene of tests/test_terms.py, N samples, horizon T) three ways: the
quadratic cost alone (nothing traced), one site term (one site's pose traced), and a custom
cost that also traces a sensor, and reports XLA's own memory analysis of each program
(argument, output, temporary bytes) beside what storing the whole ``mjx.Data`` per state
would take. Writes benchmarks/results/trace_memory.json and prints a table.

    python scripts/trace_memory.py [--samples 1024] [--horizon 30]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))

from benchmarks.machine import machine_info  # noqa: E402
from mjx_mppi import make_task  # noqa: E402
from mjx_mppi.sim._rollout import make_rollout  # noqa: E402
from test_terms import ARM  # noqa: E402


def tasks(model, horizon):
    """(label, task) of the three tracing levels."""

    def sensor_cost(traj, params):
        return jnp.sum(traj.sensordata["tip_pos"] ** 2) + jnp.sum(
            (traj.site_xpos["fingertip"] - params["goal"]) ** 2
        )

    return [
        ("nothing traced (quadratic cost)", make_task(model, horizon=horizon, qpos_weight=1.0)),
        (
            "one site term",
            make_task(model, horizon=horizon, sites=[dict(name="fingertip", mocap="target")]),
        ),
        (
            "site + sensor (custom cost)",
            make_task(
                model,
                horizon=horizon,
                cost=sensor_cost,
                params={"goal": [0, 0, 0]},
                trace={"sites": ["fingertip"], "sensors": ["tip_pos"]},
            ),
        ),
    ]


def measure(task, samples):
    """XLA's memory analysis of the compiled batched rollout, in bytes."""
    dtype = jnp.result_type(float)
    params = {k: jnp.asarray(v, dtype) for k, v in task.params.items()}
    args = (
        jnp.zeros((samples, task.horizon, task.nu), dtype),
        jnp.asarray(task.qpos0, dtype),
        jnp.asarray(task.qvel0, dtype),
        params,
    )
    compiled = jax.jit(make_rollout(task).batched).lower(*args).compile()
    stats = compiled.memory_analysis()
    return {
        "argument_bytes": int(stats.argument_size_in_bytes),
        "output_bytes": int(stats.output_size_in_bytes),
        "temp_bytes": int(stats.temp_size_in_bytes),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1024)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "trace_memory.json"))
    args = parser.parse_args()
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    model = mujoco.MjModel.from_xml_string(ARM)
    data = mjx.make_data(mjx.put_model(model))
    whole = (
        sum(np.asarray(x).nbytes for x in jax.tree.leaves(data)) * args.samples * (args.horizon + 1)
    )
    rows = [
        {"trace": label, **measure(task, args.samples)}
        for label, task in tasks(model, args.horizon)
    ]
    report = {
        "machine": machine_info(),
        "backend": jax.default_backend(),
        "samples": args.samples,
        "horizon": args.horizon,
        "whole_mjx_data_per_state_bytes": whole,
        "rows": rows,
    }
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    device = report["machine"]["device"] if report["backend"] != "cpu" else report["machine"]["cpu"]
    print(f"N = {args.samples}, T = {args.horizon}, {report['backend']} ({device})")
    print(f"{'trace':<34}{'temp MiB':>10}{'output MiB':>12}")
    for r in rows:
        print(f"{r['trace']:<34}{r['temp_bytes'] / 2**20:>10.2f}{r['output_bytes'] / 2**20:>12.2f}")
    print(f"{'(whole mjx.Data at every state)':<34}{whole / 2**20:>10.2f}")


if __name__ == "__main__":
    main()
