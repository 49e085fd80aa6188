"""First compile of one planner step, this library against hydrax, on hydrax's own scenes (CPU).

Issue 29 asks that the first-compile time per planner step be no slower than the public MJX
planner's on the same scene on the CPU, both in one run. hydrax (github.com/vincekurtz/hydrax)
is not a dependency: give a checkout of it and a folder with its Python dependencies (flax,
interpax; see the command below), and it is imported from there in a child process of its own.

    pip install --target /tmp/hyd -c constraints.txt flax interpax   # constraints: this venv's
                                                                     # jax, jaxlib, numpy, mujoco
    python scripts/compile_vs_peer.py --peer /path/to/hydrax --peer-site /tmp/hyd \\
        --out benchmarks/results/compile_vs_peer.json

For each scene (hydrax's cart-pole swing-up and particle, their MJCFs as shipped, the planner
settings of hydrax's examples: MPPI, N = 128 / 16, noise 0.3, temperature 0.1 / 0.01, cubic /
zero-order knots, 4 / 11 of them, horizon 1.0 / 0.25 s) and each planner, ``--repeats`` fresh
processes (no persistent compilation cache in either) each time the first call of the planner
step (trace, lower, compile and one run: what a user waits for), JAX's own split of it
(tracing, lowering, XLA compilation) and the median of ten later calls. Our step is
``Planner.step`` (warm start, one update of the rollouts, the plan choice), hydrax's
``jax.jit(controller.optimize)`` (knot shift, rollouts, one update), each from the scene's
start. Our task files are written next to the results (cost: the peer's terms as our quadratic
and site terms; compile time does not depend on the weights). The rows alternate between the
two planners so that drift of a shared machine falls on both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

SCENES = {
    "cart_pole": {
        "peer_task": "from hydrax.tasks.cart_pole import CartPole as T",
        "peer_mppi": "num_samples=128, noise_level=0.3, temperature=0.1, spline_type='cubic', "
        "plan_horizon=1.0, num_knots=4",
        "mjcf": "hydrax/models/cart_pole/scene.xml",
        "ours": """model = "{mjcf}"
body = "cart"
[controls]
horizon_seconds = 1.0
spline = "cubic"
knots = 4
[cost]
qpos_target = [0.0, 3.141592653589793]
qpos_weight = [1.0, 1.0]
qvel_weight = [0.01, 0.01]
control_weight = [0.01]
terminal_qpos_weight = [1.0, 10.0]
[bounds]
controls = "clip"
[planner]
num_samples = 128
iterations = 1
sigma = 0.3
temperature = 0.1
step_size = "mppi"
""",
    },
    "particle": {
        "peer_task": "from hydrax.tasks.particle import Particle as T",
        "peer_mppi": "num_samples=16, noise_level=0.3, temperature=0.01, spline_type='zero', "
        "plan_horizon=0.25, num_knots=11",
        "mjcf": "hydrax/models/particle/scene.xml",
        "ours": """model = "{mjcf}"
body = "pointmass"
[controls]
horizon_seconds = 0.25
spline = "zero"
knots = 11
[[cost.site]]
name = "pointmass"
mocap = "goal"
weight = 5.0
terminal_weight = 5.0
[cost]
qvel_weight = [0.1, 0.1]
control_weight = [0.1, 0.1]
[bounds]
controls = "clip"
[planner]
num_samples = 16
iterations = 1
sigma = 0.3
temperature = 0.01
step_size = "mppi"
""",
    },
}

# Both children: JAX's compile events summed, then the first call and ten later ones timed.
_PRELUDE = """
import json, statistics, sys, time
import jax
from jax import monitoring
events = {}
def listen(name, duration, **kw):
    events[name] = events.get(name, 0.0) + duration
monitoring.register_event_duration_secs_listener(listen)
"""
_TIMING = """
t0 = time.perf_counter(); jax.block_until_ready(call()); first = time.perf_counter() - t0
later = []
for _ in range(10):
    t0 = time.perf_counter(); jax.block_until_ready(call()); later.append(time.perf_counter() - t0)
pick = lambda key: sum(v for k, v in events.items() if k.endswith(key))
print("RESULT " + json.dumps({
    "first_call_s": first,
    "tracing_s": pick("jaxpr_trace_duration"),
    "lowering_s": pick("jaxpr_to_mlir_module_duration"),
    "xla_compile_s": pick("backend_compile_duration"),
    "later_call_s": statistics.median(later),
}))
"""
PEER_CHILD = (
    _PRELUDE
    + """
{peer_task}
from hydrax.algs import MPPI
task = T()
ctrl = MPPI(task, {peer_mppi})
data = task.make_data()
import mujoco
mj_data = mujoco.MjData(task.mj_model)
data = data.replace(qpos=mj_data.qpos, qvel=mj_data.qvel, mocap_pos=mj_data.mocap_pos,
                    mocap_quat=mj_data.mocap_quat)
params = ctrl.init_params()
optimize = jax.jit(ctrl.optimize)
call = lambda: optimize(data, params)
"""
    + _TIMING
)
OURS_CHILD = (
    _PRELUDE
    + """
import numpy as np
from mjx_mppi import Planner, load_settings, load_task
task = load_task({path!r})
planner = Planner(task, load_settings({path!r}))
state = planner.init()
q, v = np.asarray(state.qpos0), np.asarray(state.qvel0)
call = lambda: planner.step(state, q, v)
"""
    + _TIMING
)


def child(code: str, pythonpath: list[str]) -> dict:
    """Run ``code`` in a fresh interpreter (no persistent compilation cache, JAX on the CPU)."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(pythonpath),
        "JAX_PLATFORMS": "cpu",
        "JAX_ENABLE_COMPILATION_CACHE": "false",
    }
    env.pop("XLA_FLAGS", None)
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode or not lines:
        return {"error": (proc.stderr or proc.stdout).strip().splitlines()[-1:]}
    return json.loads(lines[-1][len("RESULT ") :])


def run_scene(name: str, scene: dict, peer: Path, peer_site: Path, repeats: int, folder: Path):
    """``repeats`` alternating pairs of fresh processes, ours first in odd pairs."""
    mjcf = peer / scene["mjcf"]
    task_file = folder / f"{name}.toml"
    task_file.write_text(scene["ours"].format(mjcf=mjcf))
    repo = str(Path(__file__).resolve().parents[1])
    codes = {
        "mjx_mppi": (OURS_CHILD.replace("{path!r}", repr(str(task_file))), [repo]),
        "hydrax": (
            PEER_CHILD.replace("{peer_task}", scene["peer_task"]).replace(
                "{peer_mppi}", scene["peer_mppi"]
            ),
            [str(peer), str(peer_site)],
        ),
    }
    rows: dict[str, list[dict]] = {"mjx_mppi": [], "hydrax": []}
    for i in range(repeats):
        order = ("mjx_mppi", "hydrax") if i % 2 == 0 else ("hydrax", "mjx_mppi")
        for who in order:
            rows[who].append(child(*codes[who]))
            print(f"  {name:10s} {who:9s} {rows[who][-1]}", flush=True)
    return {"task_file": scene["ours"].format(mjcf=mjcf), "runs": rows}


def summary(results: dict) -> list[str]:
    """The markdown table: medians over the fresh processes."""
    lines = [
        "| scene | planner | first call s (median) | tracing s | lowering s | XLA s | "
        "later call ms | processes |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, scene in results["scenes"].items():
        for who, runs in scene["runs"].items():
            good = [r for r in runs if "error" not in r]
            if not good:
                lines.append(f"| {name} | {who} | failed: {runs[0]['error']} | | | | | 0 |")
                continue

            def med(key, scale=1.0, rows=good):
                return f"{scale * statistics.median(r[key] for r in rows):.2f}"

            lines.append(
                f"| {name} | {who} | {med('first_call_s')} | {med('tracing_s')} | "
                f"{med('lowering_s')} | {med('xla_compile_s')} | "
                f"{med('later_call_s', 1e3)} | {len(good)} |"
            )
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--peer", required=True, help="a hydrax checkout")
    parser.add_argument("--peer-site", required=True, help="a folder with flax and interpax")
    parser.add_argument("--repeats", type=int, default=3, help="fresh processes per planner")
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--out", required=True, help="write the JSON here")
    args = parser.parse_args()
    peer, site = Path(args.peer).resolve(), Path(args.peer_site).resolve()
    if not (peer / "hydrax" / "alg_base.py").is_file():
        parser.error(f"--peer {peer} is not a hydrax checkout (no hydrax/alg_base.py)")
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    except (OSError, StopIteration):
        pass
    results = {"machine": {"cpu": cpu, "cores": os.cpu_count()}, "scenes": {}}
    with tempfile.TemporaryDirectory() as folder:
        for name in args.scenes.split(","):
            results["scenes"][name] = run_scene(
                name, SCENES[name], peer, site, args.repeats, Path(folder)
            )
            Path(args.out).write_text(json.dumps(results, indent=1))
    print(f"\nFirst compile of one planner step, fresh processes, {cpu} ({os.cpu_count()} cores)\n")
    print("\n".join(summary(results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
