"""Time and memory of robust planning against the number of model variants R (issue 16, item 3).

For each scene and R, one planner iteration (``Planner.update``: N samples, each rolled out in
all R variants, the risk measure, the weights and the step) is compiled once and timed: the
compile time, the median wall time of ``--repeats`` calls after a warm-up, the rollouts per
second (N R / time) and XLA's memory analysis of the compiled program (temporary buffers,
arguments, outputs, generated code: the device memory one iteration needs). ``R = 0`` is the
nominal task without ``[randomize]``, the baseline. Scenes:

- ``dubins_car``: every pillar shifted by up to +-0.15 m in x and y (no contacts in this scene);
- ``pusher``: the ball's mass (x0.5..2) and sliding friction (0.3..1.0) and the post's position
  (+-0.02 m in x and y): contacts on, the ball's dynamics change with the variant.

Writes ``--out`` (default benchmarks/results/robust_bench.json) after every row, and prints the
markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

import jax

from benchmarks.machine import machine_info
from mjx_mppi import Planner, load_settings, load_task
from mjx_mppi.tasks import _randomize as randomize

SCENES = {
    "dubins_car": {
        "position": [dict(prefix="pillar_", lower=[-0.15, -0.15, 0.0], upper=[0.15, 0.15, 0.0])]
    },
    "pusher": {
        "mass": [dict(body="object", lower=0.5, upper=2.0)],
        "friction": [dict(geom="object", lower=0.3, upper=1.0)],
        "position": [dict(geom="post", lower=[-0.02, -0.02, 0.0], upper=[0.02, 0.02, 0.0])],
    },
}


def measure(task, num_samples: int, repeats: int) -> dict:
    """Compile time, memory analysis and median time of one ``Planner.update`` on ``task``."""
    planner = Planner(
        task, load_settings(task.source, num_samples=num_samples, iterations=1, step_size="mppi")
    )
    state = planner.init(seed=0)
    start = time.perf_counter()
    compiled = planner.update.lower(state).compile()
    compile_s = time.perf_counter() - start
    memory = compiled.memory_analysis()
    jax.block_until_ready(compiled(state))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state, info = compiled(state)
        jax.block_until_ready(info)
        times.append(time.perf_counter() - start)
    field = lambda name: int(getattr(memory, name, 0) or 0)
    return dict(
        compile_s=compile_s,
        time_s=statistics.median(times),
        times_s=times,
        temp_bytes=field("temp_size_in_bytes"),
        argument_bytes=field("argument_size_in_bytes"),
        output_bytes=field("output_size_in_bytes"),
        code_bytes=field("generated_code_size_in_bytes"),
    )


def run(args) -> dict:
    record = {
        "machine": machine_info(),
        "load_average_start": os.getloadavg(),
        "num_samples": args.num_samples,
        "repeats": args.repeats,
        "scenes": {},
    }
    out = Path(args.out)
    for scene in args.scenes:
        nominal = load_task(scene)
        rows = []
        for count in args.variants:
            task = (
                nominal
                if count == 0
                else dataclasses.replace(
                    nominal,
                    randomization=randomize.parse(
                        nominal.mj_model, {"variants": count, **SCENES[scene]}, scene
                    ),
                )
            )
            row = dict(variants=count, **measure(task, args.num_samples, args.repeats))
            row["rollouts_per_s"] = args.num_samples * max(count, 1) / row["time_s"]
            rows.append(row)
            record["scenes"][scene] = rows
            record["load_average_end"] = os.getloadavg()
            out.write_text(json.dumps(record, indent=1))
            print(
                f"{scene} R={count}: {row['time_s'] * 1e3:.1f} ms, temp "
                f"{row['temp_bytes'] / 2**20:.1f} MiB, "
                f"compile {row['compile_s']:.1f} s",
                flush=True,
            )
    return record


def table(record: dict) -> str:
    """The markdown table of a record."""
    lines = [
        "| scene | R | time per iteration (ms) | x nominal | rollouts / s | temp memory (MiB) | "
        "arguments + outputs (KiB) | compile (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    mib = 2.0**20
    for scene, rows in record["scenes"].items():
        base = next((r for r in rows if r["variants"] == 0), rows[0])
        for r in rows:
            lines.append(
                f"| {scene} | {'nominal' if r['variants'] == 0 else r['variants']} | "
                f"{r['time_s'] * 1e3:.1f} | "
                f"{r['time_s'] / base['time_s']:.2f} | {r['rollouts_per_s']:.3g} | "
                f"{r['temp_bytes'] / mib:.2f} | "
                f"{(r['argument_bytes'] + r['output_bytes']) / 1024:.1f} | {r['compile_s']:.1f} |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    parser.add_argument("--variants", nargs="+", type=int, default=[0, 1, 2, 4, 8, 16])
    parser.add_argument("--num-samples", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", default="benchmarks/results/robust_bench.json")
    parser.add_argument(
        "--table", default=None, help="print the markdown table of this JSON file and exit"
    )
    args = parser.parse_args(argv)
    record = json.loads(Path(args.table).read_text()) if args.table else run(args)
    print(table(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
