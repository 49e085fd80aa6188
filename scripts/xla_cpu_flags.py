"""XLA CPU flags against compile time and run time of one planner step, each in a fresh process.

Why the test suite sets ``--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false``
(tests/conftest.py): compiling dominates the tests, and this measures what each flag set costs
and buys, against the default flags (the baseline) in the same run. For every flag set and
task, a fresh Python process builds ``Planner(task, Settings().replace(num_samples=N,
iterations=K))``, times its first ``planner.step`` (trace + lower + compile + run; JAX's
monitoring events split it) and the best of ``--repeats`` later steps (run time only).

    python scripts/xla_cpu_flags.py [--tasks dubins_car double_integrator] [--samples 64 1024]
    [--out docs]

Writes ``OUT/xla_cpu_flags.json`` and prints a markdown table naming the CPU. The flags go
to XLA through ``XLA_FLAGS`` in the child's environment (a user's own XLA_FLAGS are dropped
there, so every row is the flag set it names).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

FLAG_SETS = {
    "default": "",
    "fusion emitters off": "--xla_cpu_use_fusion_emitters=false",
    "O0": "--xla_backend_optimization_level=0",
    "O0 + fusion emitters off (tests)": "--xla_backend_optimization_level=0 "
    "--xla_cpu_use_fusion_emitters=false",
}

CHILD = r"""
import json, sys, time
import jax
events = {}
def listen(event, seconds, **kwargs):
    name = event.rsplit("/", 1)[-1]
    events[name] = events.get(name, 0.0) + seconds
jax.monitoring.register_event_duration_secs_listener(listen)
from mjx_mppi import Planner, Settings, load_settings, load_task
task = load_task(sys.argv[1])
settings = Settings().replace(num_samples=int(sys.argv[2]), iterations=int(sys.argv[3]),
                              sigma=0.3, step_size="mppi", seed=3)
planner = Planner(task, settings)
state = planner.init()
t0 = time.perf_counter()
controls, state, info = planner.step(state, task.qpos0, task.qvel0)
jax.block_until_ready(controls)
first = time.perf_counter() - t0
runs = []
for _ in range(int(sys.argv[4])):
    t0 = time.perf_counter()
    controls, state, info = planner.step(state, task.qpos0, task.qvel0)
    jax.block_until_ready(controls)
    runs.append(time.perf_counter() - t0)
print(json.dumps(dict(first_step_s=first, step_s=min(runs),
                      trace_s=events.get("jaxpr_trace_duration", 0.0),
                      lower_s=events.get("jaxpr_to_mlir_module_duration", 0.0),
                      compile_s=events.get("backend_compile_duration", 0.0))))
"""


def measure(task: str, samples: int, iterations: int, repeats: int, flags: str) -> dict:
    """One fresh process under ``XLA_FLAGS=flags``: the first step's parts and the step's run
    time."""
    env = {
        k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")
    }
    env.update(XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    done = subprocess.run(
        [sys.executable, "-c", CHILD, task, str(samples), str(iterations), str(repeats)],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    if done.returncode != 0:
        raise SystemExit(
            f"the child for {task} N={samples} under {flags!r} failed:\n{done.stderr[-2000:]}"
        )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    """Parse the command line, measure every (task, N, flag set), write JSON, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["dubins_car", "double_integrator"])
    parser.add_argument("--samples", nargs="+", type=int, default=[64, 1024])
    parser.add_argument(
        "--iterations", type=int, default=2, help="K inner iterations per step (default 2)"
    )
    parser.add_argument(
        "--repeats", type=int, default=5, help="timed steps after the first (default 5)"
    )
    parser.add_argument("--out", default="benchmarks/results", help="folder of xla_cpu_flags.json")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from benchmarks.machine import machine_info

    rows = []
    for task in args.tasks:
        for samples in args.samples:
            for name, flags in FLAG_SETS.items():
                rows.append(
                    dict(
                        task=task,
                        num_samples=samples,
                        iterations=args.iterations,
                        flag_set=name,
                        xla_flags=flags,
                        **measure(task, samples, args.iterations, args.repeats, flags),
                    )
                )
    result = dict(machine=machine_info(), rows=rows)
    (out / "xla_cpu_flags.json").write_text(json.dumps(result, indent=2))
    machine = result["machine"]
    print(
        f"machine: {machine['cpu']} ({machine['cpu_cores']} cores); planner.step, K = "
        f"{args.iterations}; "
        "ratios against the default flags of the same task and N, this run"
    )
    print(
        "| task | N | flags | first step (s) | trace + lower (s) | XLA compile (s) | step (ms) | "
        "compile vs default | step vs default |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        base = next(
            r
            for r in rows
            if r["task"] == row["task"]
            and r["num_samples"] == row["num_samples"]
            and r["flag_set"] == "default"
        )
        print(
            f"| {row['task']} | {row['num_samples']} | {row['flag_set']} | "
            f"{row['first_step_s']:.2f} | "
            f"{row['trace_s'] + row['lower_s']:.2f} | {row['compile_s']:.2f} | "
            f"{1e3 * row['step_s']:.1f} | "
            f"{row['compile_s'] / base['compile_s']:.2f} | {row['step_s'] / base['step_s']:.2f} |"
        )
    return result


if __name__ == "__main__":
    main()
