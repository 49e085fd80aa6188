"""Check and tune the scenes arm_reach, cartpole_swingup and pusher (issue 14, item 6).

    python scripts/tune_scenes.py check [SCENE ...]   # models load, MJX agrees with C MuJoCo,
    ms/step
    python scripts/tune_scenes.py grid [SCENE ...]    # the grid below on seeds 0-2
    python scripts/tune_scenes.py seeds [SCENE ...]   # the chosen cell on seeds 0-9

Results go to benchmarks/results/scenes/tuning.json (each command replaces its own entries).
Closed loop on
the C MuJoCo plant: each MPC step runs ``Planner.step`` (K inner iterations, the mean applied,
warm start) from the plant's state and applies the first control with ``mj_step``. The loop is
written out here rather than ``mjx_mppi.run_mpc`` because, when it was written, the goal test
took qpos coordinates only, and the arm's goal is a fingertip distance; each scene's goal test is
its
``goal_error`` (scripts/scene_costs.py) against ``tolerance``. An episode ends ``hold_steps``
after the goal is first reached (``held``: the error stayed within twice the tolerance that
long), at ``max_steps``, or when no feasible plan exists. ``collisions`` counts executed states
whose C MuJoCo ``mj_geomDistance`` between robot and obstacle geoms is negative.

Rules, fixed before any grid run (after the pilots listed in PILOTS):
- N = 256 antithetic samples, K = 1, tau = 1, eta = 1 (step_size "mppi"), plan = mean
  (Algorithm 1), controls clipped to the ctrlrange, mean initialised at zero. tau = 1 and the
  unit step are the paper's; K = 1 is its MPPI row (its multi-step rows, K = 5 and 10, cost
  5-10x per MPC step on this shared 2-core CPU), N = 256 instead of its 1000 for the same reason.
- Grid: sigma in SIGMAS x horizon in HORIZONS[scene], each cell on seeds 0, 1, 2. Every
  scene's commands saturate at |u| = 1 in the motor (forcerange), so sigma is in those units.
- Chosen cell: the most successes (goal reached) over the 3 seeds; ties broken by the most
  held, then the fewest mean MPC steps to the goal, then the smaller horizon (cheaper), then
  the smaller sigma. Every cell is published in benchmarks/results/scenes/tuning.json.
- Then the chosen cell on seeds 0-9, reported whole (success, held, steps, collisions, ms per
  MPC step, compile time). Seeds 0-2 are reused, so the 10-seed rate is not independent of
  the choice; seeds 3-9 are.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import scene_costs as sc  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "scenes" / "tuning.json"
NUM_SAMPLES, ITERATIONS, TEMPERATURE = 256, 1, 1.0
SIGMAS = (0.3, 0.6, 1.0)
HORIZONS = {"arm_reach": (15, 25), "cartpole_swingup": (25, 40), "pusher": (15, 25)}

# Single episodes (seed 100, outside the grid's and the table's seeds) run while the scenes and
# costs were designed, before the rule above was fixed; what each one changed.
PILOTS = [
    "cartpole, weights 0.1x today's, ctrl clipped at +-1, sigma 0.6, T 30: goal at step 54, not "
    "held (swings 0.18 rad "
    "about upright): weights scaled 10x",
    "arm, fingertip weight 100 (tau = 1): goal at step 13, then drifted 0.09 m away (cost "
    "differences near the goal "
    "well below tau, so the weights were flat): weights scaled 100x; with 1e4 the goal at step 32, "
    "held",
    "pusher with a box: C MuJoCo and MJX differed by 6-8 cm within 20 steps of a push (point "
    "contact on a face): "
    "box replaced by a ball; solver iterations 2 left contacts unconverged (box jumped 10 cm): 4 "
    "(pusher), 6 (arm)",
    "pusher, post beside the push line, pusher starting beyond it: the pusher reached the ball's "
    "front and pushed it "
    "away; layout changed so the post blocks the way to the ball's back",
    "pusher, velocity servos clipped at +-0.4 m/s: the sampling mean drifted to 2.25 m/s, outside "
    "the range, where "
    "every clipped sample is the same, and stayed (the pusher ran off): all three scenes got a "
    "command range of +-3 "
    "that saturates in the motor (forcerange +-1), so the control cost sees and limits the command",
    "pusher, weights 1e3 / 1e2: stopped at step 1, no feasible plan (the mean of the ESS = 2.6 "
    "best samples cut "
    "through the post): weights scaled 10x (ESS = 1); then the goal at step 30, held",
    "cartpole, 10x weights, saturating motor, sigma 0.6, T 30: goal at step 56, not held (cart at "
    "its rail limit); "
    "arm, saturating motors, sigma 0.6, T 20: goal at step 24, held",
]
GRID_SEEDS, FINAL_SEEDS = (0, 1, 2), tuple(range(10))


@dataclasses.dataclass(frozen=True)
class Scene:
    """How one scene is planned and judged (the task file holds the rest)."""

    name: str
    make_cost: Callable[[Any], Callable | None]  # mj_model -> custom cost (None: the file's)
    make_goal_error: Callable[[Any], Callable[[np.ndarray], float]]  # mj_model -> qpos -> error
    tolerance: float
    max_steps: int
    hold_steps: int
    robot_geoms: tuple[str, ...] = ()
    obstacle_geoms: tuple[str, ...] = ()
    contact_case: Callable[[Any], tuple[np.ndarray, np.ndarray]] | None = (
        None  # -> (qpos0, ctrl (nu,))
    )


def _arm_contact(model):
    """The arm dropped from its start with every motor at -1: it lands on the rods and table."""
    return np.array([1.2, -1.2, -0.6]), -np.ones(model.nu)


def _pusher_contact(model):
    """The pusher just behind the ball, pushing it along +x at full force, slightly off-centre."""
    qpos = model.qpos0.copy()
    qpos[:2] = np.array([-0.07, 0.0]) - model.body("pusher").pos[:2]
    return qpos, np.array([1.0, 0.1])


def _cartpole_contact(model):
    """The cart driven into its rail limit (x = 1.5) from x = 1.2."""
    return np.array([1.2, 0.5]), np.ones(model.nu)


SCENES = {
    "arm_reach": Scene(
        "arm_reach",
        lambda m: sc.arm_cost(sc.arm_geometry(m)),
        lambda m: lambda q, g=sc.arm_geometry(m): sc.arm_goal_error(g, q),
        tolerance=0.02,
        max_steps=100,
        hold_steps=12,
        robot_geoms=("upper_arm", "forearm", "hand"),
        obstacle_geoms=("obstacle_high", "obstacle_low"),
        contact_case=_arm_contact,
    ),
    "cartpole_swingup": Scene(
        "cartpole_swingup",
        lambda m: None,
        lambda m: sc.cartpole_goal_error,
        tolerance=0.1,
        max_steps=160,
        hold_steps=20,
        contact_case=_cartpole_contact,
    ),
    "pusher": Scene(
        "pusher",
        lambda m: sc.pusher_cost(sc.pusher_geometry(m)),
        lambda m: lambda q, g=sc.pusher_geometry(m): sc.pusher_goal_error(g, q),
        tolerance=0.05,
        max_steps=150,
        hold_steps=12,
        robot_geoms=("pusher", "object"),
        obstacle_geoms=("post",),
        contact_case=_pusher_contact,
    ),
}


def load(scene: Scene, horizon: int | None = None):
    """The scene's task (custom cost in place), with the horizon replaced if given."""
    import mujoco

    from mjx_mppi import load_task

    path = ROOT / "models" / f"{scene.name}.toml"
    model = mujoco.MjModel.from_xml_path(str(ROOT / "models" / f"{scene.name}.xml"))
    task = load_task(path, cost=scene.make_cost(model))
    return task if horizon is None else dataclasses.replace(task, horizon=int(horizon))


# -- check -------------------------------------------------------------------------------------


def _agreement(task, qpos0, controls) -> dict[str, float]:
    """Max |MJX - C MuJoCo| of qpos and qvel over 20 steps of ``controls`` (20, model.nu) from
    qpos0, and how many of those steps had constraints (contacts, limits) active in C MuJoCo."""
    import jax
    import mujoco

    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    model = task.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    reference, constrained = [], 0
    for u in controls:
        data.ctrl[:] = u
        mujoco.mj_step(model, data)
        constrained += data.nefc > 0
        reference.append(np.concatenate([data.qpos, data.qvel]))
    mx = mjx.put_model(model)
    start = mjx.make_data(mx).replace(qpos=jax.numpy.asarray(qpos0, jax.numpy.float32))

    def step(d, u):
        d = mjx.step(mx, d.replace(ctrl=u))
        return d, jax.numpy.concatenate([d.qpos, d.qvel])

    _, states = jax.jit(lambda d, us: jax.lax.scan(step, d, us))(
        start, jax.numpy.asarray(controls, jax.numpy.float32)
    )
    error = np.abs(np.asarray(states, np.float64) - np.array(reference))
    return {
        "qpos_max_error": float(error[:, : model.nq].max()),
        "qvel_max_error": float(error[:, model.nq :].max()),
        "steps_with_constraints": int(constrained),
    }


def _step_timing(task, num_samples: int = NUM_SAMPLES, calls: int = 20) -> dict[str, float]:
    """Compile time and ms per ``jit(vmap(mjx.step))`` call at the task's start, N samples."""
    import jax
    import jax.numpy as jnp

    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    mx = task.mjx_model
    one = mjx.make_data(mx).replace(
        qpos=jnp.asarray(task.qpos0, jnp.float32), qvel=jnp.asarray(task.qvel0, jnp.float32)
    )
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_samples, *x.shape)), one)
    step = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))
    t0 = time.perf_counter()
    out = jax.block_until_ready(step(batch))
    compile_s = time.perf_counter() - t0
    # The step's own output can differ from the input batch in weak types, so its first call on
    # that output compiles again: warm that up too.
    out = jax.block_until_ready(step(out))
    t0 = time.perf_counter()
    for _ in range(calls):
        out = step(out)
    jax.block_until_ready(out)
    return {
        "step_compile_s": compile_s,
        "ms_per_vmapped_step": 1000 * (time.perf_counter() - t0) / calls,
    }


# What `check` accepts (it exits non-zero beyond): float32 MJX against float64 C MuJoCo over
# 20 steps, and the closed-form obstacle distances against mj_geomDistance (metres).
CHECK_BOUNDS = {
    "random_controls.qpos_max_error": 1e-3,
    "contact_case.qpos_max_error": 1e-3,
    "closed_form_vs_mj_geomDistance": 1e-5,
}


def _nested(result: dict, key: str) -> float:
    """``result["a"]["b"]`` for key ``"a.b"`` (0 where the scene has no such entry)."""
    for part in key.split("."):
        result = result.get(part, 0.0) if isinstance(result, dict) else 0.0
    return float(result)


def check(scene: Scene) -> dict[str, Any]:
    """Loads in C MuJoCo and ``mjx.put_model``; MJX vs C over 20 steps (random controls, and a
    contact case); ms per vmapped step at N = 256; the closed-form distances against C MuJoCo."""
    import mujoco

    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    task = load(scene)
    model = task.mj_model
    mjx.put_model(model)
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    random_controls = np.random.default_rng(0).uniform(lo, hi, size=(20, model.nu))
    out = {
        "nq": model.nq,
        "nv": model.nv,
        "nu": model.nu,
        "timestep": model.opt.timestep,
        "integrator": mujoco.mjtIntegrator(model.opt.integrator).name,
        "random_controls": _agreement(task, task.qpos0, random_controls),
    }
    qpos0, ctrl = scene.contact_case(model)
    out["contact_case"] = _agreement(task, qpos0, np.tile(ctrl, (20, 1)))
    out.update(_step_timing(task))
    if scene.obstacle_geoms:
        out["closed_form_vs_mj_geomDistance"] = _distance_check(scene, model)
    return out


def _distance_check(scene: Scene, model) -> float:
    """Max |closed-form clearance - mj_geomDistance| over 2000 random states (collisions
    included)."""
    import jax.numpy as jnp
    import mujoco

    rng = np.random.default_rng(1)
    data = mujoco.MjData(model)
    worst = 0.0
    for _ in range(2000):
        if scene.name == "arm_reach":
            qpos = rng.uniform(model.jnt_range[:, 0], model.jnt_range[:, 1])
            closed = float(sc.arm_clearance(sc.arm_geometry(model), jnp.asarray(qpos)))
        else:
            qpos = model.qpos0.copy()
            qpos[:4] = rng.uniform([-0.05, -0.25, -0.2, -0.1], [0.25, 0.05, 0.1, 0.2])
            closed = float(sc.pusher_clearance(sc.pusher_geometry(model), jnp.asarray(qpos)))
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        worst = max(
            worst,
            abs(
                closed
                - sc.clearance(model, data, list(scene.robot_geoms), list(scene.obstacle_geoms))
            ),
        )
    return worst


# -- closed loop -------------------------------------------------------------------------------


def episode(scene: Scene, task, sigma: float, seed: int) -> dict[str, Any]:
    """One closed-loop episode on the C MuJoCo plant (module docstring); its metrics."""
    import jax
    import mujoco

    from mjx_mppi import Planner, load_settings

    config = load_settings(
        task.source,
        num_samples=NUM_SAMPLES,
        iterations=ITERATIONS,
        temperature=TEMPERATURE,
        sigma=sigma,
        step_size="mppi",
        plan_choice="mean",
        antithetic=True,
    )
    planner = Planner(task, config)
    model, goal_error = task.mj_model, scene.make_goal_error(task.mj_model)
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
    mujoco.mj_forward(model, data)
    t0 = time.perf_counter()
    state = planner.init(seed=seed)
    jax.block_until_ready(planner.step(state, np.asarray(state.qpos0), np.asarray(state.qvel0)))
    compile_s = time.perf_counter() - t0
    dtype = np.dtype(state.qpos0.dtype)
    errors, clearances, step_times, path = [goal_error(data.qpos)], [], [], [data.qpos.copy()]
    reached, reason = None, "step limit"
    for step in range(scene.max_steps):
        start = time.perf_counter()
        _, next_state, info = planner.step(state, data.qpos.astype(dtype), data.qvel.astype(dtype))
        result = planner.result(info, next_state)
        if not result.feasible:
            reason = f"no feasible plan at step {step}"
            break
        data.ctrl[:] = np.asarray(task.full_controls(result.controls[0]))
        mujoco.mj_step(model, data)
        mujoco.mj_forward(model, data)
        step_times.append(time.perf_counter() - start)
        state = next_state
        errors.append(goal_error(data.qpos))
        path.append(data.qpos.copy())
        if scene.obstacle_geoms:
            clearances.append(
                sc.clearance(model, data, list(scene.robot_geoms), list(scene.obstacle_geoms))
            )
        if reached is None and errors[-1] <= scene.tolerance:
            reached = step + 1
        if reached is not None and step + 1 >= reached + scene.hold_steps:
            reason = "goal reached and held window done"
            break
    held = (
        reached is not None
        and len(errors) > reached + scene.hold_steps
        and max(errors[reached : reached + scene.hold_steps + 1]) <= 2 * scene.tolerance
    )
    return {
        "seed": seed,
        "success": reached is not None,
        "held": bool(held),
        "steps_to_goal": reached,
        "steps_run": len(step_times),
        "reason": reason,
        "final_error": errors[-1],
        "min_error": min(errors),
        "collisions": int(np.sum(np.array(clearances) < 0)),
        "min_clearance": min(clearances, default=float("inf")),
        "ms_per_step": 1000 * float(np.mean(step_times)) if step_times else float("nan"),
        "compile_s": compile_s,
        "path": np.round(np.array(path), 4).tolist(),
    }


def run_cells(scene: Scene, cells, seeds) -> list[dict[str, Any]]:
    """Episodes for every (sigma, horizon) cell and seed, printed as they finish."""
    rows = []
    for sigma, horizon in cells:
        task = load(scene, horizon)
        for seed in seeds:
            row = {"sigma": sigma, "horizon": horizon, **episode(scene, task, sigma, seed)}
            rows.append(row)
            print(
                f"{scene.name} sigma={sigma} T={horizon} seed={seed}: success={row['success']} "
                f"held={row['held']} "
                f"steps={row['steps_to_goal']} final_error={row['final_error']:.3f} "
                f"collisions={row['collisions']} "
                f"{row['ms_per_step']:.0f} ms/step compile {row['compile_s']:.1f} s "
                f"({row['reason']})",
                flush=True,
            )
    return rows


def choose(rows: list[dict[str, Any]]) -> tuple[float, int]:
    """The chosen (sigma, horizon) by the module docstring's rule."""
    cells = {}
    for r in rows:
        cells.setdefault((r["sigma"], r["horizon"]), []).append(r)

    def key(cell):
        runs = cells[cell]
        steps = [r["steps_to_goal"] for r in runs if r["success"]]
        return (
            -sum(r["success"] for r in runs),
            -sum(r["held"] for r in runs),
            np.mean(steps) if steps else np.inf,
            cell[1],
            cell[0],
        )

    return min(cells, key=key)


def _save(section: str, scene: str, value) -> None:
    """Replace results[section][scene] in benchmarks/results/scenes/tuning.json."""
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results.setdefault(section, {})[scene] = value
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1) + "\n")


def _environment() -> dict[str, Any]:
    """The machine the numbers come from, when they are saved (after the runs)."""
    import platform

    import jax

    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "load_average_at_save": os.getloadavg()[0],
        "jax_devices": len(jax.devices()),
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=["check", "grid", "seeds"])
    parser.add_argument("scenes", nargs="*", default=list(SCENES))
    args = parser.parse_args()
    import jax

    # Cells differ in sigma only (an array in the planner state), so their programs are identical:
    # the persistent cache compiles each (scene, horizon) once; each row's compile_s says so.
    jax.config.update(
        "jax_compilation_cache_dir", os.environ.get("TUNE_SCENES_CACHE", "/tmp/tune_scenes_cache")
    )
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    for name in args.scenes:
        scene = SCENES[name]
        if args.command == "check":
            result = check(scene)
            print(name, json.dumps(result))
            _save("check", name, {**result, "environment": _environment()})
            failed = [key for key, bound in CHECK_BOUNDS.items() if _nested(result, key) > bound]
            if failed:
                raise SystemExit(f"{name}: {failed} above {[CHECK_BOUNDS[k] for k in failed]}")
        elif args.command == "grid":
            cells = [(s, h) for h in HORIZONS[name] for s in SIGMAS]
            rows = run_cells(scene, cells, GRID_SEEDS)
            sigma, horizon = choose(rows)
            print(f"{name}: chosen sigma = {sigma}, horizon = {horizon}")
            for row in rows:
                row.pop("path")
            _save(
                "grid",
                name,
                {
                    "rows": rows,
                    "chosen": {"sigma": sigma, "horizon": horizon},
                    "pilots": PILOTS,
                    "environment": _environment(),
                },
            )
        else:
            chosen = json.loads(RESULTS.read_text())["grid"][name]["chosen"]
            rows = run_cells(scene, [(chosen["sigma"], chosen["horizon"])], FINAL_SEEDS)
            for row in rows[1:]:
                row.pop("path")  # seed 0's executed path is kept for docs/scenes pictures
            _save("seeds", name, {"rows": rows, "chosen": chosen, "environment": _environment()})


if __name__ == "__main__":
    main()
