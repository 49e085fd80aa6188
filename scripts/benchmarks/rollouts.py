"""The ``rollouts`` section: MJX rollout throughput against the floor and native C MuJoCo."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mjx_mppi.sim import make_rollout

from .baselines import NativeRollout, sample_controls, scored_rollout
from .timing import compile_timed, failure, kernel_count, throughput_row, time_calls


def time_jitted(fn, controls, horizon: int, config) -> tuple[dict, Any]:
    """Compile and time ``fn(controls (N, T, nu)) -> (cost (N,), feasible (N,))``; returns the
    row (timing, sample-steps per second, compile seconds, kernels) and the compiled program."""
    compiled, compile_s = compile_timed(fn, controls)
    row = throughput_row(
        controls.shape[0], horizon, time_calls(lambda: compiled(controls), config), compile_s
    )
    row["kernels"] = kernel_count(compiled)
    return row, compiled


def time_native(native: NativeRollout, controls, floor, config) -> dict:
    """Time ``mujoco.rollout`` of controls (N, T, nu), states only; the floor's numpy scoring of
    those states is timed once beside it (``score_s``)."""
    u = np.asarray(controls, np.float64)
    full = native.full_controls(u)
    row = throughput_row(u.shape[0], u.shape[1], time_calls(lambda: native.states(full), config))
    if floor is not None:
        states = native.states(full)
        t0 = time.perf_counter()
        native.score(states, u, floor)
        row["score_s"] = time.perf_counter() - t0
    return row


def log_row(log, task, name: str, row: dict) -> None:
    """One progress line of a throughput row."""
    log(
        f"  {task.name:18s} {name:6s} N={row['N']:7d} {row['median_s'] * 1e3:9.3f} ms  "
        f"{row['sample_steps_per_s']:.3g} steps/s"
    )


def bench_rollouts(task, config, floor, log) -> dict:
    """Throughput of the MJX rollout, the floor and native C MuJoCo for each N in
    ``config.sizes`` (controls (N, T, nu)); a method stops at its first failure or once one call
    takes over ``config.max_call_s``. Ends with the baselines' agreement with MJX."""
    fns = {"mjx": scored_rollout(make_rollout(task).batched, task)}
    if floor is not None:
        fns["floor"] = scored_rollout(floor.make_floor(task), task)
    native = NativeRollout(task, config.native_threads)
    out = {
        "horizon": task.horizon,
        "mjx": [],
        "floor": [],
        "native": [],
        "native_threads": native.threads,
        "agreement": None,
    }
    stopped: dict[str, str] = {}
    first: dict[str, Any] = {}  # compiled programs at the smallest N, reused by the agreement check
    try:
        for n in config.sizes:
            controls = sample_controls(task, n)
            for name, fn in fns.items():
                if name in stopped:
                    continue
                try:
                    row, compiled = time_jitted(fn, controls, task.horizon, config)
                except Exception as exc:  # noqa: BLE001 - record and go on with the other sizes
                    stopped[name] = failure(exc)
                    out[name].append({"N": n, "error": stopped[name]})
                    continue
                first.setdefault(name, (controls, compiled))
                out[name].append(row)
                log_row(log, task, name, row)
                if row["median_s"] > config.max_call_s:
                    stopped[name] = f"time budget: {row['median_s']:.2f} s per call at N={n}"
            if "native" not in stopped:
                row = time_native(native, controls, floor, config)
                out["native"].append(row)
                log_row(log, task, "native", row)
                if row["median_s"] > config.max_call_s:
                    stopped["native"] = f"time budget: {row['median_s']:.2f} s per call at N={n}"
        if "mjx" in first:
            out["agreement"] = agreement(first, native, floor)
    finally:
        native.close()
    out["stopped"] = stopped
    return out


def compare(cost: np.ndarray, feasible: np.ndarray, other_cost, other_feasible) -> dict:
    """Feasibility agreement and the largest relative cost difference (over samples feasible
    in both) of another method's cost (N,) / feasible (N,) against MJX's."""
    other_feasible = np.asarray(other_feasible)
    both = feasible & other_feasible
    rel = np.abs(np.asarray(other_cost)[both] - cost[both]) / np.maximum(np.abs(cost[both]), 1e-12)
    return {
        "feasibility_agreement": float(np.mean(other_feasible == feasible)),
        "max_relative_cost_difference": float(rel.max()) if rel.size else None,
    }


def agreement(first: dict, native: NativeRollout, floor) -> dict:
    """How closely the baselines compute the same function as the MJX rollout, on the same
    controls (N, T, nu) (``first[name] = (controls, compiled)`` at the smallest N)."""
    controls, mjx_compiled = first["mjx"]
    cost, feasible = (np.asarray(x) for x in mjx_compiled(controls))
    result: dict[str, Any] = {
        "N": int(controls.shape[0]),
        "mjx_feasible_fraction": float(feasible.mean()),
    }
    if floor is not None and "floor" in first:
        result["floor"] = compare(cost, feasible, *first["floor"][1](controls))
        u = np.asarray(controls, np.float64)
        result["native"] = compare(
            cost, feasible, *native.score(native.states(native.full_controls(u)), u, floor)
        )
    return result
