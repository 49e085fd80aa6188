"""The ``mpc`` section: closed-loop Dubins episodes for each row of the paper's Table 1."""

from __future__ import annotations

import contextlib
import re
import statistics
import tempfile

import jax
import numpy as np

from mjx_mppi import load_settings, run_mpc
from mjx_mppi.core import LogNormalMixtureFamily

from .config import PAPER_RUNTIME_S
from .planning import make_planner, task_settings
from .timing import error_text


def mpc_planner(task, method: str):
    """The planner of one row of the paper's Table 1 (N and sigma from the task file)."""
    settings = task_settings(task)
    n = settings.sampling.num_samples
    if method == "Log-MPPI":
        sigma = float(np.mean(settings.algorithm.sigma))
        # sigma_ln = 0.5: the benchmark needs the NLN's work per iteration, not tuned tails.
        family = LogNormalMixtureFamily.with_variance(
            sigma, 0.5, task.horizon, task.nu, settings.sampling.antithetic
        )
        return make_planner(task, n, 1, family=family)
    return make_planner(task, n, int(re.search(r"K=(\d+)", method).group(1)))


@contextlib.contextmanager
def persistent_cache(directory: str):
    """JAX's persistent compilation cache in ``directory`` for the duration (then restored)."""
    from jax.experimental.compilation_cache import compilation_cache

    old = (
        jax.config.jax_compilation_cache_dir,
        jax.config.jax_persistent_cache_min_compile_time_secs,
    )
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    compilation_cache.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_compilation_cache_dir", old[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old[1])
        compilation_cache.reset_cache()


def episode_record(result, seed: int) -> dict:
    """One episode's numbers (an ``MpcResult`` of S steps: wall time, compile time, per step)."""
    return {
        "seed": seed,
        "steps": result.steps,
        "success": bool(result.success),
        "wall_time_s": result.wall_time,
        "compile_time_s": result.compile_time,
        "time_per_step_s": result.wall_time / max(result.steps, 1),
        "mean_acceptance": float(np.mean(result.acceptance)) if result.steps else 0.0,
        "average_plan_cost": float(np.mean(result.plan_cost)) if result.steps else None,
    }


def method_row(method: str, plant: str, planner, runs: list[dict]) -> dict:
    """The medians over seeds of one (method, plant) pair, with the paper's runtime."""
    return {
        "method": method,
        "plant": plant,
        "N": planner.sampling.num_samples,
        "K": planner.sampling.iterations,
        "runs": runs,
        "wall_time_s": statistics.median(r["wall_time_s"] for r in runs),
        "time_per_step_s": statistics.median(r["time_per_step_s"] for r in runs),
        "steps": statistics.median(r["steps"] for r in runs),
        "successes": sum(r["success"] for r in runs),
        "first_compile_s": runs[0]["compile_time_s"],
        "later_compile_s": statistics.median(r["compile_time_s"] for r in runs[1:])
        if len(runs) > 1
        else None,
        "paper_runtime_s": PAPER_RUNTIME_S.get(method),
    }


def bench_mpc(task, config, log) -> list[dict]:
    """Closed-loop Dubins episodes: wall time per episode and per MPC step.

    ``run_mpc`` with the MJX plant compiles its episode on every call; a persistent
    compilation cache (fresh for this run) makes the second and later seeds load it instead,
    so ``first_compile_s`` is a cold compile and the others show the cache.
    """
    with tempfile.TemporaryDirectory() as cache, persistent_cache(cache):
        return [
            row for method in config.mpc_methods for row in bench_method(task, method, config, log)
        ]


def bench_method(task, method: str, config, log) -> list[dict]:
    """The rows of one Table 1 method, one per plant of ``config.mpc_plants``."""
    try:
        planner = mpc_planner(task, method)
    except Exception as exc:  # noqa: BLE001 - a method that cannot be built is a failed row
        return [{"method": method, "error": error_text(exc)}]
    rows = []
    for plant in config.mpc_plants:
        mpc_config = load_settings(task.source, plant=plant).mpc
        runs = []
        try:
            for seed in config.mpc_seeds:
                runs.append(episode_record(run_mpc(planner, mpc_config, seed=seed), seed))
        except Exception as exc:  # noqa: BLE001
            rows.append({"method": method, "plant": plant, "error": error_text(exc), "runs": runs})
            continue
        row = method_row(method, plant, planner, runs)
        rows.append(row)
        log(
            f"  {method:14s} {plant:6s} {row['wall_time_s']:7.3f} s/episode  "
            f"{row['time_per_step_s'] * 1e3:8.3f} ms/step"
            f"  ({row['steps']:.0f} steps, compile {row['first_compile_s']:.1f} s)"
        )
    return rows
