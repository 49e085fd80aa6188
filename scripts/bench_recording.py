"""Cost of recording: file size and wall-time overhead of a Rerun recording on a CPU plan.

A 10-iteration, 1024-sample plan of the bundled Dubins task, timed (median of repeats after
warm-up, device synchronised) four ways: no recording (logged_samples = 0), the on-device
trace only (logged_samples = M), the trace written to a new .rrd file per plan (file, scene
and blueprint included), and the trace logged into a recording that is already open; and the
logging alone (one plan's fetched output logged again into an open file). Writes JSON and
prints a table.

    python scripts/bench_recording.py [--repeats 7] [--max-logged-samples 64] [--out docs]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import jax
import mujoco
import numpy as np

from benchmarks.machine import machine_info
from mjx_mppi import Planner, load_settings, load_task
from mjx_mppi.recording._recorder import Recorder


def timed(fn, repeats: int) -> float:
    fn()  # warm-up (compilation)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--max-logged-samples", type=int, default=64)
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    task = load_task("dubins_car")
    base = load_settings(task.source, iterations=10, num_samples=1024)
    plain = Planner(task, base)
    traced = Planner(task, base.replace(logged_samples=args.max_logged_samples))
    data = mujoco.MjData(task.mj_model)
    data.qpos[:] = task.qpos0
    workdir = Path(tempfile.mkdtemp())
    sizes = []

    def run(planner):
        state, diagnostics = planner.optimize(planner.init())
        jax.block_until_ready(diagnostics)
        return diagnostics

    def run_recorded():
        path = workdir / f"run{len(sizes)}.rrd"
        with Recorder(
            path, task.mj_model, data, max_logged_samples=args.max_logged_samples
        ) as recorder:
            diagnostics = jax.tree.map(np.asarray, run(traced))
            recorder.log_iterations(diagnostics, diagnostics)
        sizes.append(path.stat().st_size)

    no_record = timed(lambda: run(plain), args.repeats)
    trace_only = timed(lambda: run(traced), args.repeats)
    recorded = timed(run_recorded, args.repeats)
    # Successive plans into one open recording (MPC steps, chunks of a long plan): the file,
    # scene and blueprint are written once, so each plan pays only for its own iterations.
    with Recorder(
        workdir / "open.rrd", task.mj_model, data, max_logged_samples=args.max_logged_samples
    ) as recorder:
        streamed = timed(
            lambda: recorder.log_iterations(*(2 * [jax.tree.map(np.asarray, run(traced))])),
            args.repeats,
        )
    # The host's share alone: one plan's output, fetched once, logged again and again (the
    # plan's own run-to-run noise, as large as the overhead on a shared CPU, drops out).
    fetched = jax.tree.map(np.asarray, run(traced))
    with Recorder(
        workdir / "log_only.rrd", task.mj_model, data, max_logged_samples=args.max_logged_samples
    ) as recorder:
        log_only = timed(lambda: recorder.log_iterations(fetched, fetched), 5 * args.repeats)
    result = {
        "machine": machine_info(),
        "task": "dubins_car",
        "num_samples": 1024,
        "iterations": 10,
        "logged_samples": args.max_logged_samples,
        "median_s": {
            "no_recording": no_record,
            "trace_on_device": trace_only,
            "trace_and_new_rrd_file": recorded,
            "trace_into_open_rrd_file": streamed,
            "logging_only": log_only,
        },
        "overhead_percent": 100 * (recorded - no_record) / no_record,
        "overhead_percent_open_file": 100 * (streamed - no_record) / no_record,
        "file_bytes": int(statistics.median(sizes)),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_recording.json").write_text(json.dumps(result, indent=2))
    print(
        f"machine: {result['machine']['cpu']} ({result['machine']['cpu_cores']} cores), Dubins "
        f"plan K=10, N=1024, M={args.max_logged_samples}"
    )
    print("| run | median wall time |\n|---|---|")
    for name, value in result["median_s"].items():
        print(f"| {name} | {1e3 * value:.1f} ms |")
    print(
        f"recording overhead: {result['overhead_percent']:.1f}% with a new file per plan, "
        f"{result['overhead_percent_open_file']:.1f}% per plan into an open file; file size "
        f"{result['file_bytes'] / 1e6:.2f} MB"
    )
    return result


if __name__ == "__main__":
    main()
