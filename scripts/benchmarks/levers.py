"""The ``levers`` section: before/after of speed levers on the Dubins task, one row each.

Every lever is built from public APIs: a task variant is a ``Task`` with other field values
(``dataclasses.replace``), a planner variant a ``[planner]`` option, a call variant a
``jax.jit`` option around the public ``Planner.update``. Nothing is patched. Each row's rollout
outputs are compared with the first row's (the baseline), so a lever that changes the function
shows up as a cost difference or a feasibility disagreement.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import jax
import numpy as np

from mjx_mppi.sim import make_rollout

from .baselines import NativeRollout, sample_controls, scored_rollout
from .planning import make_planner, time_plan, time_update
from .timing import (
    bytes_accessed,
    compile_timed,
    error_text,
    kernel_count,
    throughput_row,
    time_calls,
)

LEVERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "baseline": ("the library as it is", ()),
    "mjx_options": (
        "springs, dampers, gravity, sensors off; solver iterations 1 (MJCF options)",
        ("lean",),
    ),
    "donate_state": ("planner state donated to the jitted update", ("donate",)),
    "shard_batch": (
        "samples split over the process's devices (Settings().replace(shard_samples=True), the "
        "CLI's CPU default)",
        ("shard",),
    ),
}
"""Lever name -> (description, parts). Parts: ``lean`` (``lean_mjx_task``), ``donate``
(``time_update(donate=True)``), ``shard`` (``Settings().replace(shard_samples=True)`` and the
rollout's controls placed with ``Planner.sample_sharding``)."""

PLANNED_LEVERS = ("baseline", "shard_batch")
"""Levers whose row also times a K-iteration plan."""


def lean_mjx_task(task):
    """The task on a copy of its model with the MJX work these scenes never need switched off:
    passive forces (springs, dampers: none in these scenes), gravity (zero here), sensors (none),
    and solver iterations cut to 1 (the solver never runs: constraints are disabled, so there
    are no constraint rows). Built as a ``Task`` with another ``mj_model`` field."""
    import mujoco

    model = copy.deepcopy(task.mj_model)
    bits = mujoco.mjtDisableBit
    model.opt.disableflags |= (
        int(bits.mjDSBL_SPRING)
        | int(bits.mjDSBL_DAMPER)
        | int(bits.mjDSBL_GRAVITY)
        | int(bits.mjDSBL_SENSOR)
    )
    model.opt.iterations = 1
    model.opt.ls_iterations = 1
    return dataclasses.replace(task, mj_model=model)


def native_beside(task, n: int, config) -> dict:
    """``mujoco.rollout`` of N sample-like control sequences (N, T, nu), timed now.

    The CPU target compares the sharded iteration with native ``mujoco.rollout`` of the same N
    rollouts, timed in the same process and minute, since a shared machine's speed drifts by
    tens of percent between sections.
    """
    native = NativeRollout(task, config.native_threads)
    try:
        full = native.full_controls(np.asarray(sample_controls(task, n), np.float64))
        return throughput_row(n, task.horizon, time_calls(lambda: native.states(full), config))
    finally:
        native.close()


def measure_lever(
    task, name: str, config, controls, n_plan: int
) -> tuple[dict, np.ndarray, np.ndarray]:
    """One lever's rollout of controls (N, T, nu), iteration and (for ``PLANNED_LEVERS``) K-plan
    at N = ``n_plan``; returns the row and the rollout's cost (N,) and feasible (N,)."""
    description, parts = LEVERS[name]
    lever_task = lean_mjx_task(task) if "lean" in parts else task
    planner = make_planner(lever_task, n_plan, config.iterations, shard_samples="shard" in parts)
    inputs = controls
    if "shard" in parts:
        inputs = jax.device_put(controls, planner.sample_sharding)
    compiled, compile_s = compile_timed(
        scored_rollout(make_rollout(lever_task).batched, lever_task), inputs
    )
    iteration = time_update(planner, config, donate="donate" in parts)
    plan = time_plan(planner, config) if name in PLANNED_LEVERS else None
    rollout = throughput_row(
        controls.shape[0], task.horizon, time_calls(lambda: compiled(inputs), config), compile_s
    )
    rollout["kernels"] = kernel_count(compiled)
    rollout["bytes_accessed"] = bytes_accessed(compiled)
    row: dict[str, Any] = {
        "lever": name,
        "description": description,
        "rollout": rollout,
        "iteration": iteration,
        "plan": plan,
    }
    if jax.default_backend() == "cpu" and "shard" in parts:
        row["native_rollout"] = native_beside(lever_task, n_plan, config)
    cost, feasible = (np.asarray(x) for x in compiled(inputs))
    return row, cost, feasible


def log_lever(log, row: dict, n_plan: int, config) -> None:
    """One progress line of a lever row."""
    rollout, iteration, plan = row["rollout"], row["iteration"], row["plan"]
    log(
        f"  lever {row['lever']:24s} rollout N={rollout['N']} {rollout['median_s'] * 1e3:8.3f} ms"
        f"  iteration N={n_plan} {iteration['median_s'] * 1e3:8.3f} ms"
        + (f"  K={config.iterations} plan {plan['median_s'] * 1e3:8.3f} ms" if plan else "")
    )


def bench_levers(task, config, log) -> list[dict]:
    """Each lever of ``config.levers``: rollout (N = ``lever_rollout_size``), iteration and
    K-plan (N = 1024 or the largest planner size below it) times, and how far its rollout
    outputs are from the first lever's (the largest cost difference over finite costs, the
    fraction of samples whose feasibility agrees)."""
    rows = []
    reference = None
    n_plan = min(1024, max(config.planner_sizes))
    controls = sample_controls(task, config.lever_rollout_size)
    for name in config.levers:
        try:
            row, cost, feasible = measure_lever(task, name, config, controls, n_plan)
        except Exception as exc:  # noqa: BLE001 - a lever that fails is a row with its error
            rows.append({"lever": name, "description": LEVERS[name][0], "error": error_text(exc)})
            log(f"  lever {name}: {rows[-1]['error']}")
            continue
        if reference is None:
            reference = (cost, feasible)
        finite = np.isfinite(reference[0])
        row["max_cost_difference_vs_first"] = float(
            np.max(np.abs(cost[finite] - reference[0][finite]), initial=0.0)
        )
        row["feasibility_agreement_vs_first"] = float(np.mean(feasible == reference[1]))
        rows.append(row)
        log_lever(log, row, n_plan, config)
    return rows
