#!/usr/bin/env bash
# A PNG of a recording as Rerun's viewer shows it (its default blueprint), rendered headless.
#
#   scripts/screenshot_recording.sh RECORDING.rrd [OUT.png]
#   scripts/screenshot_recording.sh --synthetic [OUT.png]
#
# OUT.png defaults to docs/rerun_screenshot.png. --synthetic first writes a recording of
# made-up planner output (a Dubins-like car among pillars; no planner involved) to a
# temporary file, so the picture can be made before a real run exists.
#
# No display, X server or browser is needed: `rerun --headless` renders offscreen through
# wgpu, which on a machine without GPU needs Mesa's Vulkan software rasteriser (lavapipe):
#   apt-get install -y mesa-vulkan-drivers
# The viewer is driven over its gRPC port with rerun.experimental.ViewerClient: open the
# file, wait until it has loaded, put the time cursor on the last iteration (or MPC step),
# wait for the start-up notifications to fade, save the screenshot.
#
# Environment: PYTHON (default: python3, with rerun-sdk 0.41 and mjx_mppi importable),
# PORT (default 9877, the viewer's gRPC port), WINDOW_SIZE (default 1600x1000), MPC_STEP (the
# MPC step to show, default the last; the last iteration for a recording without MPC steps).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
port="${PORT:-9877}"
window_size="${WINDOW_SIZE:-1600x1000}"

if [[ $# -lt 1 ]]; then
    sed -n '2,5p' "${BASH_SOURCE[0]}" >&2
    exit 2
fi
recording="$1"
out="$(realpath -m "${2:-$repo/docs/rerun_screenshot.png}")"
export PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}"

if [[ "$recording" == "--synthetic" ]]; then
    recording="$(mktemp -d)/synthetic.rrd"
    "$python" - "$recording" <<'EOF'
import sys

import mujoco
import numpy as np

from mjx_mppi.core import iteration_info
from mjx_mppi.recording import Recorder

SCENE = """
<mujoco>
  <asset><material name="pillar" rgba="0.8 0.5 0.2 1"/>
    <mesh name="rock" vertex="0 0 0  1 0 0  0 1 0  0 0 1" scale="0.5 0.5 0.5"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" rgba="0.3 0.3 0.35 1"/>
    <geom name="pillar_1" type="capsule" size="0.4" fromto="2 3 0 2 3 1" material="pillar"/>
    <geom name="pillar_2" type="capsule" size="0.4" fromto="4 2 0 4 2 1" material="pillar"/>
    <geom name="drum" type="cylinder" size="0.4 0.5" pos="3 5 0.5" rgba="0.2 0.6 0.8 1"/>
    <geom name="crate" type="box" size="0.4 0.3 0.5" pos="5 4 0.5" euler="0 0 30" rgba="0.6 0.2 0.6 1"/>
    <geom name="bush" type="ellipsoid" size="0.5 0.3 0.2" pos="1 5 0.2" rgba="0.2 0.8 0.3 1"/>
    <geom name="rock" type="mesh" mesh="rock" pos="6 1 0" rgba="0.9 0.9 0.2 1"/>
    <geom name="goal" type="sphere" size="0.2" pos="6 6 0.2" rgba="0 1 0 0.5"/>
    <body name="car" pos="0 0 0.2">
      <joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/><joint type="hinge" axis="0 0 1"/>
      <geom name="car" type="sphere" size="0.2"/>
    </body>
  </worldbody>
</mujoco>
"""
OBSTACLES = np.array([[2, 3], [4, 2], [3, 5], [5, 4]])
GOAL = np.array([6.0, 6.0])


def positions(turn_rate, speed=4.0, dt=0.1):
    """(..., T) turn rates -> (..., T+1, 3) Dubins-car positions from (0, 0), heading +y."""
    heading = np.pi / 2 + np.cumsum(turn_rate * dt, axis=-1) - turn_rate * dt
    steps = speed * dt * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    xy = np.concatenate([np.zeros(turn_rate.shape[:-1] + (1, 2)), np.cumsum(steps, axis=-2)], axis=-2)
    return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), 0.2)], axis=-1)


def cost(path):
    return 0.05 * np.sum((path[..., 1:, :2] - GOAL) ** 2, axis=(-1, -2))


def synthetic_plan(num_iterations=10, num_samples=1024, horizon=20, num_logged=64, seed=0):
    """Plain MPPI (eta = 1, tau = 1) on the car, in numpy: output shaped like the planner's."""
    rng = np.random.default_rng(seed)
    mean = np.zeros(horizon)
    diagnostics, trace = [], []
    for _ in range(num_iterations):
        noise = 2.0 * rng.standard_normal((num_samples, horizon))
        turn_rate = np.clip(mean + noise, -1.5 * np.pi, 1.5 * np.pi)
        path = positions(turn_rate)
        clearance = np.linalg.norm(path[:, :, None, :2] - OBSTACLES, axis=-1).min(axis=(1, 2))
        feasible = clearance > 0.6
        sample_cost = cost(path) + 1e-3 * np.sum(turn_rate**2, axis=1)
        best = sample_cost[feasible].min()
        log_w = np.where(feasible, -(sample_cost - best), -np.inf)
        weights = np.exp(log_w) / np.exp(log_w).sum()
        order = np.argsort(-weights)
        half = num_logged // 2
        # The planner's selection: the heaviest samples plus a random subset of the rest.
        rest = rng.choice(order[half:], num_logged - half, replace=False)
        logged = np.concatenate([order[:half], rest])
        update = weights @ turn_rate - mean
        diagnostics.append(dict(
            free_energy=best - np.log(np.exp(log_w).sum() / num_samples),
            mean_cost=cost(positions(mean)),
            best_sample_cost=best,
            grad_norm=np.linalg.norm(update),
            ess=1.0 / np.sum(weights**2),
            acceptance=feasible.mean(),
            step_size=1.0,
            status=0,
            mean=mean[:, None].copy(),
        ))
        trace.append(dict(sample_positions=path[logged], sample_weights=weights[logged],
                          sample_feasible=feasible[logged], weights=weights,
                          mean_positions=positions(mean)))
        mean = mean + update
    info = iteration_info(**{name: np.asarray([d[name] for d in diagnostics]) for name in diagnostics[0]},
                          **{name: np.asarray([t[name] for t in trace]) for name in trace[0]})
    return info, info  # the planner's IterationInfo, as diagnostics and trace


with Recorder(sys.argv[1], mujoco.MjModel.from_xml_string(SCENE)) as recorder:
    recorder.log_iterations(*synthetic_plan())
EOF
fi

# The viewer binary itself, not `python -m rerun_cli`: that wrapper runs it as a child, which
# killing the wrapper would leave running.
rerun="$("$python" -c 'import os, rerun_cli; print(os.path.dirname(rerun_cli.__file__))')/rerun"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
"$rerun" --headless --hide-welcome-screen --port "$port" --window-size "$window_size" \
    >"$(mktemp -t rerun_headless.XXXXXX.log)" 2>&1 &
viewer=$!
trap 'kill "$viewer" 2>/dev/null || true' EXIT

"$python" - "$(realpath "$recording")" "$out" "$port" <<'EOF'
import os
import sys
import time

from rerun.experimental import ViewerClient

from mjx_mppi.recording import read_summary

recording, out, port = sys.argv[1], sys.argv[2], sys.argv[3]
summary = read_summary(recording)
client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
deadline = time.monotonic() + 60
while True:
    try:
        client.get_state()
        break
    except Exception:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.5)
client.open(recording)
while client.get_state().loading:
    time.sleep(0.5)
if summary.mpc_steps:
    step = int(os.environ.get("MPC_STEP", summary.mpc_steps[-1]))
    client.set_time("mpc_step", sequence=step, play_state="paused")
else:
    client.set_time("iteration", sequence=summary.iterations[-1], play_state="paused")
# The viewer's start-up notifications cover the top right corner for a few seconds.
time.sleep(8)
client.save_screenshot(out)
print(out)
EOF
