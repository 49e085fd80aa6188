"""The ``planner`` and ``scaling`` sections: one planner iteration and one K-iteration plan."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax

from mjx_mppi import Planner, Settings, load_settings

from .timing import compile_timed, failure, kernel_count, time_calls


def task_settings(task, **options) -> Settings:
    """The task's own settings (its task file's ``[planner]`` and ``[mpc]``; the generated push
    scenes': ``contact_scene.PUSH_SETTINGS``) with ``options`` on top."""
    from .contact_scene import PUSH_SETTINGS

    if Path(task.source).suffix == ".toml":
        return load_settings(task.source, **options)
    return Settings().replace(
        **{**(PUSH_SETTINGS if task.name.startswith("push_") else {}), **options}
    )


def make_planner(task, n: int, iterations: int, *, family=None, **overrides) -> Planner:
    """A planner of N = ``n`` samples and K = ``iterations`` that never stops early.

    Every constant step-size policy does the same work per iteration (eta is an array in the
    state); "mppi" skips the Hessian rollout that "lipschitz" needs before the first plan.
    ``overrides`` are further planner options by their ``[planner]`` names (e.g. ``shard_samples``).
    """
    settings = task_settings(
        task, num_samples=n, iterations=iterations, tolerance=0.0, step_size="mppi", **overrides
    )
    return Planner(task, settings, family=family)


def time_update(planner: Planner, config, donate: bool = False) -> dict:
    """One planner iteration (``planner.update``), chained: each call continues from the last
    one's state. ``donate``: the state's buffers are donated to the call (a jit around the
    public ``update`` with ``donate_argnums=0``). Adds compile seconds and kernels."""
    update = jax.jit(planner.update, donate_argnums=0) if donate else planner.update
    state = planner.init()
    compiled, compile_s = compile_timed(update, state)
    holder = [compiled(state)[0]]

    def call():
        """One update continuing from the last call's state: (state, IterationInfo)."""
        holder[0], info = compiled(holder[0])
        return holder[0], info

    return {**time_calls(call, config), "compile_s": compile_s, "kernels": kernel_count(compiled)}


def time_plan(planner: Planner, config) -> dict:
    """One K-iteration plan (``planner.optimize``: the K-loop in one program) from the same
    start."""
    state = planner.init()
    compiled, compile_s = compile_timed(planner.optimize, state)
    return {**time_calls(lambda: compiled(state), config), "compile_s": compile_s}


def bench_planner(task, config, log) -> list[dict]:
    """Iteration and K-plan times for each N in ``config.planner_sizes`` (T from the task)."""
    rows = []
    for n in config.planner_sizes:
        planner = make_planner(task, n, config.iterations)
        update = time_update(planner, config)
        plan = time_plan(planner, config)
        rows.append(
            {
                "N": n,
                "horizon": task.horizon,
                "K": config.iterations,
                "iteration": update,
                "plan": plan,
            }
        )
        log(
            f"  {task.name:18s} N={n:6d} iteration {update['median_s'] * 1e3:8.3f} ms (compile "
            f"{update['compile_s']:.1f} s)"
            f"  K={config.iterations} plan {plan['median_s'] * 1e3:8.3f} ms (compile "
            f"{plan['compile_s']:.1f} s)"
        )
    return rows


def scaling_by_n(task, config, known: dict, log) -> list[dict]:
    """Iteration time for each N in ``config.sizes`` at the task's T, reusing ``known``
    timings (keyed by (N, T), updated in place); stops at a failure or a call over budget."""
    rows = []
    for n in config.sizes:
        timing = known.get((n, task.horizon))
        if timing is None:
            try:
                timing = time_update(make_planner(task, n, 1), config)
            except Exception as exc:  # noqa: BLE001 - the largest N may not fit
                rows.append({"N": n, "error": failure(exc)})
                break
            known[(n, task.horizon)] = timing
        rows.append({"N": n, "horizon": task.horizon, **timing})
        log(f"  scaling N={n:7d} T={task.horizon:3d} {timing['median_s'] * 1e3:9.3f} ms")
        if timing["median_s"] > config.max_call_s:
            break
    return rows


def bench_scaling(task, config, planner_rows: list[dict], log) -> dict:
    """Planner iteration time against N (T as in the task) and against T (each N of
    ``config.scaling_sizes``), reusing the planner section's rows where they match."""
    known = {(r["N"], r["horizon"]): r["iteration"] for r in planner_rows}
    by_n = scaling_by_n(task, config, known, log)
    by_t = []
    for n in config.scaling_sizes:
        for horizon in config.scaling_horizons:
            timing = known.get((n, horizon))
            if timing is None:
                timing = time_update(
                    make_planner(dataclasses.replace(task, horizon=horizon), n, 1), config
                )
            by_t.append({"N": n, "horizon": horizon, **timing})
            log(f"  scaling N={n:7d} T={horizon:3d} {timing['median_s'] * 1e3:9.3f} ms")
    return {"by_N": by_n, "by_T": by_t, "latency_bound": latency_knee(by_n)}


def latency_knee(rows: list[dict]) -> dict | None:
    """Where the device stops being latency-bound: the largest N whose iteration takes under
    twice the smallest N's, and the N from which per-sample time is within 2x of its minimum.
    ``rows``: ``{"N", "median_s"}`` by increasing N (rows without a time are skipped)."""
    rows = [r for r in rows if "median_s" in r]
    if len(rows) < 2:
        return None
    base = rows[0]["median_s"]
    flat = max(r["N"] for r in rows if r["median_s"] < 2 * base)
    per_sample = [r["median_s"] / r["N"] for r in rows]
    best = min(per_sample)
    saturated = next(r["N"] for r, p in zip(rows, per_sample) if p <= 2 * best)
    return {
        "flat_until_N": flat,
        "throughput_within_2x_from_N": saturated,
        "best_per_sample_s": best,
    }
