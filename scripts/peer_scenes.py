"""A peer planner's moving-target scene in closed loop: clip (0.2) against reject, and against
another mjx_mppi's clip (issue 28).

The scene (``scripts/peer_scenes/particle.xml`` / ``.toml``) is a planar point mass following a
mocap target, written here from the description of a public MJX planner's scene; the settings
are that planner's as described: N = 128, one iteration per control step, T = 25 at dt = 0.01,
11 zero-order knots, sigma 0.3, temperature 0.01, the mean applied, the C MuJoCo plant.

Rule, fixed before the run: seeds 0..19 for every arm; 400 MPC steps; the target starts at
(0.1, 0.1) and jumps to (-0.1, 0.05) at MPC step 100. Success: the mass within 0.01 m of the
target for 100 consecutive steps (1 s) after the jump. The loop is written here with the
planner's public ``init`` / ``step`` / ``with_params`` (as in 0.1, so that an older mjx_mppi runs
the same script: ``--label 0.1`` with that version's Python); the first control of the plan is
applied, C MuJoCo clamping it to the ctrlrange as the plant does. Also reported: the step of
the first arrival after the jump and the largest |mean| of the sampling family over the run
(the knots; outside [-1, 1] the applied plan saturates).

    python scripts/peer_scenes.py --label 0.2 --out out/peer_0.2.json
    /path/to/old/.venv/bin/python scripts/peer_scenes.py --label 0.1 --modes clip --out ...
    python scripts/peer_scenes.py --table out/peer_0.2.json out/peer_0.1.json
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

SCENE = ROOT / "scripts" / "peer_scenes" / "particle.toml"
STEPS, JUMP, HOLD, TOLERANCE = 400, 100, 100, 0.01
START_TARGET, JUMP_TARGET = (0.1, 0.1, 0.0), (-0.1, 0.05, 0.0)
SETTINGS = dict(
    num_samples=128,
    iterations=1,
    sigma=0.3,
    temperature=0.01,
    knots=11,
    spline="zero",
    plan_choice="mean",
    step_size="mppi",
)


def episode(planner, task, seed: int) -> dict:
    """One closed-loop episode; its outcome."""
    import mujoco

    model = task.mj_model
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
    data.mocap_pos[0] = START_TARGET
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pointmass")
    state = planner.init(seed=seed, params={"mocap_pos": np.array([START_TARGET])})
    dtype = np.asarray(state.qpos0).dtype
    run, held_from, arrived, largest_mean = 0, None, None, 0.0
    for step in range(STEPS):
        if step == JUMP:
            state = planner.with_params(state, {"mocap_pos": np.array([JUMP_TARGET])})
            data.mocap_pos[0] = JUMP_TARGET
        controls, state, _ = planner.step(state, data.qpos.astype(dtype), data.qvel.astype(dtype))
        largest_mean = max(largest_mean, float(np.max(np.abs(np.asarray(state.theta)))))
        data.ctrl[:] = np.asarray(controls[0], np.float64)
        mujoco.mj_step(model, data)
        inside = np.linalg.norm(data.xpos[body][:2] - data.mocap_pos[0][:2]) <= TOLERANCE
        if step >= JUMP:
            if inside and arrived is None:
                arrived = step
            run = run + 1 if inside else 0
            if run >= HOLD and held_from is None:
                held_from = step - HOLD + 1
    return {
        "seed": seed,
        "success": held_from is not None,
        "arrived_after_jump": arrived,
        "held_from": held_from,
        "largest_abs_mean": largest_mean,
    }


# The cost-weight grid (``--grid``), fixed before it ran: the file's weights were the first guess
# (100 / 0.1 / 0.01), and 3 of 20 clip episodes held. Each cell runs clip on the tuning seeds;
# the chosen cell has the most successes, ties going to the earliest mean hold start, then to
# the earlier cell in this order. The table's seeds 0..19 are not among the tuning seeds.
POSITION_WEIGHTS = (100.0, 1000.0)
VELOCITY_WEIGHTS = (0.1, 1.0, 10.0)
CONTROL_WEIGHTS = (0.01, 0.1)
TUNING_SEEDS = range(100, 105)
TUNED = ROOT / "scripts" / "peer_scenes" / "particle_tuned.toml"


def scene_text(position: float, velocity: float, control: float) -> str:
    """particle.toml with these cost weights (the body's running and terminal weight, qvel's,
    the controls')."""
    text = SCENE.read_text()
    for old, new in (
        (
            "weight = 100.0\nterminal_weight = 100.0",
            f"weight = {position}\nterminal_weight = {position}",
        ),
        ("qvel_weight = [0.1, 0.1]", f"qvel_weight = [{velocity}, {velocity}]"),
        ("control_weight = [0.01, 0.01]", f"control_weight = [{control}, {control}]"),
    ):
        assert old in text, old
        text = text.replace(old, new)
    return text


def grid(out: Path | None) -> dict:
    """Every cell of the weight grid on the tuning seeds (clip); writes the chosen cell's scene
    to ``particle_tuned.toml`` beside particle.toml."""
    import itertools
    import tempfile

    from mjx_mppi import Planner, Settings, load_task

    cells = []
    folder = Path(tempfile.mkdtemp(prefix="peer-grid-"))
    (folder / "particle.xml").write_text((SCENE.parent / "particle.xml").read_text())
    for position, velocity, control in itertools.product(
        POSITION_WEIGHTS, VELOCITY_WEIGHTS, CONTROL_WEIGHTS
    ):
        path = folder / "particle.toml"
        path.write_text(scene_text(position, velocity, control))
        task = load_task(path, control_bounds="clip")
        planner = Planner(task, Settings().replace(**SETTINGS))
        episodes = [episode(planner, task, seed) for seed in TUNING_SEEDS]
        wins = [e for e in episodes if e["success"]]
        cell = dict(
            position_weight=position,
            velocity_weight=velocity,
            control_weight=control,
            successes=len(wins),
            mean_held_from=float(np.mean([e["held_from"] for e in wins])) if wins else None,
            episodes=episodes,
        )
        cells.append(cell)
        print(
            f"  w_pos {position:g} w_vel {velocity:g} w_u {control:g}: {len(wins)}/"
            f"{len(episodes)} held, mean hold start {cell['mean_held_from']}",
            flush=True,
        )
    chosen = min(
        range(len(cells)),
        key=lambda i: (-cells[i]["successes"], cells[i]["mean_held_from"] or np.inf, i),
    )
    best = cells[chosen]
    TUNED.write_text(
        "# particle.toml with the cost weights chosen by scripts/peer_scenes.py --grid (its rule\n"
        "# and every cell: benchmarks/results/peer_scenes/grid.json)\n"
        + scene_text(best["position_weight"], best["velocity_weight"], best["control_weight"])
    )
    result = dict(
        rule="most successes on the tuning seeds (clip), then the earliest mean hold start, "
        "then the earlier cell",
        tuning_seeds=list(TUNING_SEEDS),
        cells=cells,
        chosen=chosen,
    )
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1) + "\n")
    return result


def run(label: str, modes: list[str], seeds: int, scene: Path = SCENE) -> dict:
    """Every seed of every mode under this Python's mjx_mppi."""
    import mjx_mppi
    from mjx_mppi import Planner, load_task

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # PlannerConfig: 0.1's name too
        from mjx_mppi import PlannerConfig

        config = PlannerConfig(**SETTINGS)
    arms = {}
    for mode in modes:
        task = load_task(scene, control_bounds=mode)
        planner = Planner(task, config)
        episodes = []
        for seed in range(seeds):
            episodes.append(episode(planner, task, seed))
            e = episodes[-1]
            print(f"  {label} {mode} seed {seed}: {e}", flush=True)
        arms[f"{mode} ({label})"] = episodes
    version = getattr(mjx_mppi, "__version__", "unknown")
    return {"label": label, "mjx_mppi_version": version, "arms": arms}


def table(files: list[str]) -> str:
    """The paired table of several runs' JSON files."""
    from benchmarks.stats import wilson

    arms = {}
    machine = None
    for f in files:
        data = json.loads(Path(f).read_text())
        arms.update(data["arms"])
        machine = machine or data.get("device")
    lines = [
        f"Device: {machine}. Seeds 0..{len(next(iter(arms.values()))) - 1}, the same in every arm.",
        "",
        "| arm | success (held 1 s after the jump) | 95 % CI | arrived after the jump | first "
        "arrival (mean step, successes) | largest abs mean (median) |",
        "| --- | ---: | --- | ---: | ---: | ---: |",
    ]
    for name, episodes in arms.items():
        wins = [e for e in episodes if e["success"]]
        ci = wilson(len(wins), len(episodes))
        arrival = np.mean([e["arrived_after_jump"] for e in wins]) if wins else float("nan")
        largest = np.median([e["largest_abs_mean"] for e in episodes])
        arrived = sum(e["arrived_after_jump"] is not None for e in episodes)
        lines.append(
            f"| {name} | {len(wins)}/{len(episodes)} | [{ci['lo']:.2f}, {ci['hi']:.2f}] | "
            f"{arrived}/{len(episodes)} | {arrival:.1f} | {largest:.2f} |"
        )
    names = list(arms)
    lines += ["", "Paired, seed by seed (row succeeded, column failed):", ""]
    lines.append("| | " + " | ".join(names) + " |")
    lines.append("| --- |" + " ---: |" * len(names))
    for a in names:
        cells = [
            sum(x["success"] and not y["success"] for x, y in zip(arms[a], arms[b])) for b in names
        ]
        lines.append(f"| {a} | " + " | ".join(map(str, cells)) + " |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default="0.2")
    parser.add_argument("--modes", nargs="+", default=["clip", "reject"])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out")
    parser.add_argument("--table", nargs="+", help="print the paired table of these JSON files")
    parser.add_argument(
        "--grid", action="store_true", help="run the cost-weight grid; write particle_tuned.toml"
    )
    parser.add_argument("--scene", type=Path, default=SCENE, help="the task file to run")
    args = parser.parse_args()
    if args.table:
        print(table(args.table))
        return
    if args.grid:
        grid(Path(args.out) if args.out else None)
        return
    result = run(args.label, args.modes, args.seeds, args.scene)
    try:
        from benchmarks.machine import device_label, machine_info

        result["device"] = device_label(machine_info())
    except ImportError:  # an older mjx_mppi's layout: the CPU model from the kernel
        models = [
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        ]
        result["device"] = f"CPU {models[0] if models else 'unknown'} ({len(models)} cores)"
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
