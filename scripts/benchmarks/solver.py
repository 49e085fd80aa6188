"""The ``solver`` section: solver settings of the planning model on the bundled contact scenes.

Why it exists (issue 29): on one H100 the 2-DoF cart-pole was the slowest bundled scene (58.8
ms per MPC step against 30-36 ms for the arm and the pusher). Its MJCF keeps MuJoCo's solver
defaults, ``iterations = 100`` and ``ls_iterations = 50``, and MJX's JAX solver runs its line
search as a ``scan`` of ``ls_iterations`` steps whose ``lax.cond`` becomes a ``select`` under
``vmap``: every solver iteration of every sample pays 50 line-search evaluations, converged or
not. The arm's and the pusher's MJCFs already set 6/10 and 4/8.

For each scene and each row of ``GRID`` (a task file's ``[planner.model]`` table; the first row
is the MJCF as written, the baseline), one program rolls out the same N sample-like control
sequences from the task's start; the row states its time (the median over ``rounds`` rounds,
the rows interleaved within each round so that drift of a shared machine falls on every row
alike), compile time, kernel-launching instructions and ``while`` loops of the optimised HLO,
and how far its states and costs are from the baseline's (the largest |qpos| difference over
every sample and step, the largest cost difference, the fraction of samples whose feasibility
agrees). Beside it, C MuJoCo steps the first ``c_samples`` of the same controls with the MJCF
as written and counts what its solver actually needed: iterations per step (``solver_niter``)
and line-search evaluations per iteration (``solver.neval``), the work a row must leave room
for.

The rule that picks a scene's setting, fixed before the run: the fastest row whose states
equal the baseline's to within ``KEEPS_PHYSICS`` (float32 rounding) on every sample with
feasibility agreeing on all of them; the baseline when no other row qualifies.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_mppi import load_task
from mjx_mppi.sim import make_rollout

from .baselines import sample_controls, scored_rollout
from .timing import error_text, kernel_count

SCENES = ("cartpole_swingup", "arm_reach", "pusher")
GRID: tuple[dict[str, Any], ...] = (
    {},
    {"ls_iterations": 8},
    {"iterations": 4, "ls_iterations": 8},
    {"iterations": 2, "ls_iterations": 4},
    {"iterations": 1},
)
"""``[planner.model]`` rows, the MJCF as written first (the baseline)."""
KEEPS_PHYSICS = 1e-5
"""Largest |qpos| difference from the baseline (metres or radians) that counts as the same
physics: float32 rounding over a horizon, not a different solution."""


def label(options: dict[str, Any]) -> str:
    """A row's name: ``"as written"`` or its options as a task file writes them."""
    return ", ".join(f"{k} = {v}" for k, v in options.items()) or "as written"


def c_solver_work(task, controls: np.ndarray) -> dict[str, float]:
    """C MuJoCo's solver work stepping ``controls`` (S, T, nu) from the task's start on the MJCF
    as written: iterations per step (mean, max) and line-search evaluations per iteration
    (mean, max), over every step of every sequence."""
    model, data = task.mj_model, mujoco.MjData(task.mj_model)
    iterations, evaluations = [], []
    for sequence in controls:
        data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
        mujoco.mj_forward(model, data)
        for u in task.host_ctrl(sequence):
            data.ctrl[:] = u
            for _ in range(task.control_period):
                mujoco.mj_step(model, data)
                n = int(data.solver_niter[0])
                iterations.append(n)
                evaluations.extend(int(data.solver[i].neval) for i in range(min(n, 1000)))
    its, evs = np.asarray(iterations), np.asarray(evaluations or [0])
    return {
        "iterations_mean": float(its.mean()),
        "iterations_max": int(its.max()),
        "ls_evaluations_mean": float(evs.mean()),
        "ls_evaluations_max": int(evs.max()),
        "limit_iterations": int(model.opt.iterations),
        "limit_ls_iterations": int(model.opt.ls_iterations),
    }


MPC_STEPS = 30


def mpc_step(task) -> dict[str, float]:
    """Milliseconds per MPC step of ``task`` on the MJX plant with its task file's planner
    (N, K as written: 256 and 1 for the bundled contact scenes), ``MPC_STEPS`` steps without
    stopping at the goal, seed 0: the episode's wall time over its steps, compilation excluded."""
    from mjx_mppi import Planner, run_mpc

    from .planning import task_settings

    settings = task_settings(task)
    planner = Planner(task, settings.replace(backend="jax"))
    config = dataclasses.replace(
        settings.mpc, plant="mjx", max_steps=MPC_STEPS, stop_at_goal=False, hold_steps=1
    )
    result = run_mpc(planner, config, seed=0)
    steps = int(np.asarray(result.controls).shape[0])
    return {
        "steps": steps,
        "ms_per_step": 1e3 * result.wall_time / max(steps, 1),
        "compile_s": result.compile_time,
        "K": planner.sampling.iterations,
        "N": planner.sampling.num_samples,
    }


def while_loops(compiled) -> int | None:
    """``while`` instructions in the optimised HLO (a scan or while_loop each, nested counted)."""
    try:
        return compiled.as_text().count(" while(")
    except Exception:  # noqa: BLE001 - not every backend exposes its HLO
        return None


def scene_rows(name: str, n: int, rounds: int, c_samples: int, log) -> dict:
    """The ``GRID`` rows of one scene (module docstring)."""
    task = load_task(name)
    controls = sample_controls(task, n)
    programs, rows = [], []
    for options in GRID:
        variant = dataclasses.replace(task, planning_options=dict(options))
        t0 = time.perf_counter()
        compiled = scored_rollout(make_rollout(variant).batched, variant).lower(controls).compile()
        states = jax.jit(
            lambda u, v=variant: (
                make_rollout(v)
                .batched(
                    u,
                    jnp.asarray(v.qpos0, u.dtype),
                    jnp.asarray(v.qvel0, u.dtype),
                    {k: jnp.asarray(x, u.dtype) for k, x in v.params.items()},
                )
                .qpos
            )
        )
        programs.append((compiled, states))
        rows.append(
            {
                "options": dict(options),
                "label": label(options),
                "compile_s": time.perf_counter() - t0,
                "kernels": kernel_count(compiled),
                "while_loops": while_loops(compiled),
                "times_s": [],
            }
        )
    for compiled, _ in programs:  # warm-up
        jax.block_until_ready(compiled(controls))
    for _ in range(rounds):
        for (compiled, _), row in zip(programs, rows, strict=True):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(controls))
            row["times_s"].append(time.perf_counter() - t0)
    reference = None
    for (compiled, states), row in zip(programs, rows, strict=True):
        cost, feasible = (np.asarray(x) for x in compiled(controls))
        qpos = np.asarray(states(controls))
        if reference is None:
            reference = (cost, feasible, qpos)
        finite = np.isfinite(reference[0]) & np.isfinite(cost)
        row["median_s"] = float(np.median(row["times_s"]))
        row["max_qpos_difference"] = float(np.max(np.abs(qpos - reference[2])))
        row["max_cost_difference"] = float(
            np.max(np.abs(cost[finite] - reference[0][finite]), initial=0.0)
        )
        row["feasibility_agreement"] = float(np.mean(feasible == reference[1]))
        row["keeps_physics"] = bool(
            row["max_qpos_difference"] <= KEEPS_PHYSICS and row["feasibility_agreement"] == 1.0
        )
        log(
            f"  solver {name:18s} {row['label']:34s} {row['median_s'] * 1e3:8.2f} ms"
            f"  kernels {row['kernels']}  while {row['while_loops']}"
            f"  max|dq| {row['max_qpos_difference']:.1e}"
        )
    chosen = choose(rows)
    work = c_solver_work(task, np.asarray(controls[:c_samples], np.float64))
    mpc = {
        row["label"]: mpc_step(dataclasses.replace(task, planning_options=dict(row["options"])))
        for row in {id(r): r for r in (rows[0], chosen)}.values()
    }
    for key, value in mpc.items():
        log(f"  solver {name:18s} MPC step, MJX plant: {key:30s} {value['ms_per_step']:8.2f} ms")
    return {
        "N": n,
        "T": task.horizon,
        "constraint_rows": int(_rows(task)),
        "c_mujoco_solver": work,
        "rows": rows,
        "chosen": chosen["label"],
        "mpc_step": mpc,
        "speedup": rows[0]["median_s"] / chosen["median_s"],
    }


def choose(rows: list[dict]) -> dict:
    """The rule (module docstring): the fastest row that keeps the physics, else the first."""
    return min(
        (r for r in rows if r["keeps_physics"]), key=lambda r: r["median_s"], default=rows[0]
    )


def _rows(task) -> int:
    """Constraint rows C MuJoCo makes at the task's start (a joint limit counts one)."""
    data = mujoco.MjData(task.mj_model)
    data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
    mujoco.mj_forward(task.mj_model, data)
    return data.nefc


def bench_solver(config, log, on_scene=None) -> dict:
    """Every scene of ``config.solver_scenes`` (module docstring) at N = ``config.solver_size``;
    ``on_scene(results so far)`` after each (a run cut short keeps its finished scenes)."""
    out: dict[str, Any] = {
        "grid": [label(o) for o in GRID],
        "rule": "fastest row with max |qpos - as written| <= "
        f"{KEEPS_PHYSICS:g} and feasibility agreeing on every sample; else as written",
    }
    for name in config.solver_scenes:
        try:
            out[name] = scene_rows(
                name, config.solver_size, config.solver_rounds, config.solver_c_samples, log
            )
        except Exception as exc:  # noqa: BLE001 - one scene's failure keeps the others
            out[name] = {"error": error_text(exc)}
            log(f"  solver {name}: {out[name]['error']}")
        if on_scene is not None:
            on_scene(out)
    return out
