"""Benchmarks: rollout throughput, planner latency and closed-loop MPC time, with baselines.

One run measures, on the default JAX device of this process, with device synchronisation and
each figure the median of repeated calls after a warm-up call (compilation timed separately):

- ``rollouts``: batched rollout throughput in sample-steps per second of both bundled tasks
  (the Dubins car with its pillars and collision feasibility) for N in ``sizes``, against
  (a) the hand-written pure-JAX rollout of the same dynamics, cost and feasibility
  (``scripts/jax_floor.py``: the floor for this hardware) and (b) native ``mujoco.rollout``
  (C MuJoCo on all CPU cores) for the same controls, its states scored in numpy.
- ``planner``: one planner iteration (sample, rollout, weights, update) and one K-iteration
  plan, N in ``planner_sizes``.
- ``mpc``: the Dubins closed-loop episode for each row of the paper's Table 1 (MPPI, Log-MPPI,
  K = 5, K = 10), with the C MuJoCo plant (host loop) and the MJX plant (one program).
- ``scaling``: planner iteration time against N and against T.
- ``levers``: before/after of the known speed levers (see ``LEVERS``) on the Dubins task, and
  XLA_FLAGS variants (``XLA_FLAG_VARIANTS``), each in a child process since XLA reads its
  flags once per process.
- ``profile``: each stage of ``mjx.step`` alone on N states (time, kernels, bytes moved).
- ``cache``: the CLI's first plan in a fresh process with a cold and a warm persistent
  compilation cache.

``main(argv)`` is the ``mjx-mppi bench`` command; ``scripts/bench.py`` is a thin wrapper. The
results are one JSON file; ``--markdown`` writes them as tables into a marked block of
docs/BENCHMARKS.md and ``--plot`` the log-log scaling figure (matplotlib, imported only then).
XLA_FLAGS are read from the environment as usual; the benchmark sets them only for the child
processes of the XLA_FLAGS variants, never at import.

The levers that need a library change are prototyped here by patching at trace time (never
by editing the library); each is checked to give the same rollout outputs as the baseline.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import datetime
import importlib.util
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

PAPER_RUNTIME_S = {"MPPI (K=1)": 16.8, "Log-MPPI": 17.1, "M-MPPI (K=5)": 34.4, "M-MPPI (K=10)": 47.8}
"""The paper's Table 1 runtimes, seconds per closed-loop run (its hardware)."""

GPU_SIZES = (256, 1024, 4096, 16384, 65536, 131072)
CPU_SIZES = (256, 1024, 4096)
XLA_FLAG_VARIANTS = {
    "command buffers off": ("--xla_gpu_enable_command_buffer=", "baseline"),
    "command buffers + WHILE/CONDITIONAL": ("--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL", "baseline"),
    "command buffers + WHILE/CONDITIONAL + loop unroll": (
        "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_command_buffer_unroll_loops=true", "baseline"),
    "one host device per core": ("--xla_force_host_platform_device_count={cores}", "baseline,shard_batch"),
}
"""Flag sets tried against the default by ``levers`` (flags, levers run under them): the GPU's
command buffers (CUDA graphs), and on the CPU one XLA device per core so the batch can be
split across cores (XLA's CPU backend runs a vmapped rollout on few threads)."""
GPU_FLAG_VARIANTS = tuple(k for k in XLA_FLAG_VARIANTS if "command buffers" in k)
CPU_FLAG_VARIANTS = ("one host device per core",)


@dataclasses.dataclass
class BenchConfig:
    """What one benchmark run measures. Defaults depend on the backend (see ``for_backend``)."""

    sections: tuple[str, ...] = ("rollouts", "planner", "mpc", "scaling", "levers", "profile", "cache")
    tasks: tuple[str, ...] = ("dubins_car", "double_integrator")
    sizes: tuple[int, ...] = CPU_SIZES
    planner_sizes: tuple[int, ...] = (1024, 16384)
    iterations: int = 10
    mpc_methods: tuple[str, ...] = tuple(PAPER_RUNTIME_S)
    mpc_plants: tuple[str, ...] = ("mujoco", "mjx")
    mpc_seeds: tuple[int, ...] = (0, 1, 2)
    scaling_horizons: tuple[int, ...] = (5, 10, 20, 40)
    scaling_sizes: tuple[int, ...] = (1024,)
    lever_rollout_size: int = 4096
    profile_sizes: tuple[int, ...] = (1024, 4096)
    levers: tuple[str, ...] = ("baseline", "unroll_scan", "no_curvature_diagnostic", "mjx_options", "donate_state", "all")
    xla_flag_variants: tuple[str, ...] = CPU_FLAG_VARIANTS
    min_repeats: int = 5
    min_total_s: float = 0.3
    max_repeats: int = 200
    max_call_s: float = 3.0
    native_threads: int = 0  # 0: all CPU cores of this process

    @classmethod
    def for_backend(cls, backend: str, quick: bool = False) -> "BenchConfig":
        if quick:
            return cls(
                sections=("rollouts", "planner", "mpc", "scaling", "levers", "profile"),
                sizes=(64,),
                planner_sizes=(64,),
                iterations=2,
                mpc_methods=("MPPI (K=1)",),
                mpc_plants=("mujoco",),
                mpc_seeds=(0,),
                scaling_horizons=(5,),
                scaling_sizes=(64,),
                lever_rollout_size=64,
                profile_sizes=(64,),
                levers=("baseline", "no_curvature_diagnostic"),
                xla_flag_variants=(),
                min_repeats=2,
                min_total_s=0.0,
                max_repeats=2,
            )
        if backend == "gpu":
            return cls(
                sections=("rollouts", "planner", "mpc", "scaling", "levers", "profile"),
                sizes=GPU_SIZES,
                scaling_horizons=(5, 10, 20, 40, 80),
                scaling_sizes=(1024, 16384),
                lever_rollout_size=131072,
                profile_sizes=(1024, 131072),
                xla_flag_variants=GPU_FLAG_VARIANTS,
                max_call_s=2.0,
            )
        # Two CPU cores: compilation dominates, so slow calls get fewer repeats.
        return cls(min_repeats=3, mpc_seeds=(0, 1))


# -- timing ---------------------------------------------------------------------------------


def time_calls(call: Callable[[], Any], config: BenchConfig) -> dict:
    """Median wall time of ``call()`` with the device synchronised, after one warm-up call.

    Repeats at least ``min_repeats`` times and until ``min_total_s`` has passed (at most
    ``max_repeats``), so microsecond calls get enough samples and slow ones few.
    """
    jax.block_until_ready(call())
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < config.max_repeats and (
        len(times) < config.min_repeats or time.perf_counter() - start < config.min_total_s
    ):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "repeats": len(times)}


def compile_timed(jitted, *args) -> tuple[Any, float]:
    """``jitted.lower(*args).compile()`` and the seconds it took (tracing included)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def _is_oom(exc: BaseException) -> bool:
    text = str(exc)
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"


def bytes_accessed(compiled) -> float | None:
    """XLA's estimate of the bytes one call reads and writes (loop bodies counted once)."""
    try:
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        return float(cost["bytes accessed"])
    except Exception:  # noqa: BLE001 - not every backend gives a cost analysis
        return None


def kernel_count(compiled) -> int | None:
    """Kernel-launching instructions (fusions, custom calls, copies) in the optimised HLO:
    a static count of the launches one call makes, loop bodies counted once."""
    try:
        text = compiled.as_text()
    except Exception:  # noqa: BLE001 - not every backend exposes its HLO
        return None
    return len(re.findall(r"\s(?:fusion|custom-call|copy)\(", text))


# -- machine ----------------------------------------------------------------------------------


def machine_info() -> dict:
    """Date, CPU, device and versions of this run."""
    import mujoco

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    device = jax.devices()[0]
    versions = {"python": platform.python_version(), "jax": jax.__version__, "numpy": np.__version__, "mujoco": mujoco.__version__}
    for dist in ("jaxlib", "mujoco-mjx"):
        try:
            from importlib.metadata import version

            versions[dist] = version(dist)
        except Exception:  # noqa: BLE001
            versions[dist] = None
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "backend": jax.default_backend(),
        "device": getattr(device, "device_kind", str(device)),
        "device_count": jax.device_count(),
        "cpu": cpu,
        "cpu_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "dtype": str(jnp.result_type(float)),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "versions": versions,
    }


# -- the floor and native baselines -------------------------------------------------------------


def load_floor(path: str | Path | None = None):
    """``scripts/jax_floor.py`` of this checkout (or ``path``) as a module, or None if absent."""
    path = Path(path) if path is not None else Path(__file__).resolve().parent.parent / "scripts" / "jax_floor.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("jax_floor", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _controls(task, n: int, seed: int = 0):
    """(n, T, nu) sample-like controls: zero mean, the task's planner sigma."""
    sigma = float(np.mean(task.planner_defaults.get("sigma", 1.0)))
    return sigma * jax.random.normal(jax.random.key(seed), (n, task.horizon, task.nu), jnp.result_type(float))


def _scored_rollout(batched, task):
    """jit of ``controls -> (cost, feasible)``: what the planner reads of a rollout."""
    dtype = jnp.result_type(float)
    qpos0, qvel0 = jnp.asarray(task.qpos0, dtype), jnp.asarray(task.qvel0, dtype)

    def scored(controls):
        out = batched(controls, qpos0, qvel0)
        return (out.cost, out.feasible) if hasattr(out, "cost") else out

    return jax.jit(scored)


class NativeRollout:
    """``mujoco.rollout`` of the task's MJCF (C MuJoCo, one MjData per thread)."""

    def __init__(self, task, threads: int = 0):
        import mujoco
        from mujoco import rollout

        self.task, self.rollout = task, rollout
        self.model = task.mj_model
        self.threads = threads or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count())
        self.datas = [mujoco.MjData(self.model) for _ in range(self.threads)]
        data = self.datas[0]
        data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state0 = np.zeros(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, data, self.state0, spec)
        self.qpos_at = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_TIME)

    def full_controls(self, controls: np.ndarray) -> np.ndarray:
        n, t, _ = controls.shape
        full = np.tile(self.task.ctrl_fixed, (n, t, 1))
        full[..., self.task.decision_actuators] = controls
        return full

    def states(self, full_controls: np.ndarray) -> np.ndarray:
        x0 = np.tile(self.state0, (full_controls.shape[0], 1))
        state, _ = self.rollout.rollout(self.model, self.datas, x0, full_controls, persistent_pool=True)
        return state

    def score(self, states: np.ndarray, controls: np.ndarray, floor) -> tuple[np.ndarray, np.ndarray]:
        """Cost and feasibility of the C states with the floor's numpy arithmetic."""
        task, nq, nv = self.task, self.model.nq, self.model.nv
        n = states.shape[0]
        qpos = np.concatenate([np.tile(task.qpos0, (n, 1, 1)), states[..., self.qpos_at : self.qpos_at + nq]], axis=1)
        qvel = np.concatenate([np.tile(task.qvel0, (n, 1, 1)), states[..., self.qpos_at + nq : self.qpos_at + nq + nv]], axis=1)
        discs = floor.pillars(task)
        clearance = floor.planar_clearance(discs, qpos[:, 1:, :2], xp=np).min(axis=1) if discs is not None else np.full(n, np.inf)
        return floor.evaluate(task, qpos, qvel, controls, clearance, xp=np)

    def close(self):
        self.rollout.shutdown_persistent_pool()


# -- sections -------------------------------------------------------------------------------------


def _row(n: int, horizon: int, timing: dict, compile_s: float | None = None) -> dict:
    row = {"N": n, **timing, "sample_steps_per_s": n * horizon / timing["median_s"]}
    if compile_s is not None:
        row["compile_s"] = compile_s
    return row


def bench_rollouts(task, config: BenchConfig, floor, log) -> dict:
    """Throughput of the MJX rollout, the floor and native C MuJoCo for each N."""
    from mjx_mppi.rollout import make_rollout

    fns = {"mjx": _scored_rollout(make_rollout(task).batched, task)}
    if floor is not None:
        fns["floor"] = _scored_rollout(floor.make_floor(task), task)
    native = NativeRollout(task, config.native_threads)
    out = {"horizon": task.horizon, "mjx": [], "floor": [], "native": [], "native_threads": native.threads, "agreement": None}
    stopped: dict[str, str] = {}
    first: dict[str, Any] = {}  # compiled programs at the smallest N, reused by the agreement check
    try:
        for n in config.sizes:
            controls = _controls(task, n)
            for name, fn in fns.items():
                if name in stopped:
                    continue
                try:
                    compiled, compile_s = compile_timed(fn, controls)
                    row = _row(n, task.horizon, time_calls(lambda: compiled(controls), config), compile_s)
                    row["kernels"] = kernel_count(compiled)
                except Exception as exc:  # noqa: BLE001 - record and go on with the other sizes
                    stopped[name] = "out of memory" if _is_oom(exc) else _error(exc)
                    out[name].append({"N": n, "error": stopped[name]})
                    continue
                first.setdefault(name, (controls, compiled))
                out[name].append(row)
                log(f"  {task.name:18s} {name:6s} N={n:7d} {row['median_s'] * 1e3:9.3f} ms  {row['sample_steps_per_s']:.3g} steps/s")
                if row["median_s"] > config.max_call_s:
                    stopped[name] = f"time budget: {row['median_s']:.2f} s per call at N={n}"
            if "native" not in stopped:
                u = np.asarray(controls, np.float64)
                full = native.full_controls(u)
                row = _row(n, task.horizon, time_calls(lambda: native.states(full), config))
                if floor is not None:
                    states = native.states(full)
                    t0 = time.perf_counter()
                    native.score(states, u, floor)
                    row["score_s"] = time.perf_counter() - t0
                out["native"].append(row)
                log(f"  {task.name:18s} native N={n:7d} {row['median_s'] * 1e3:9.3f} ms  {row['sample_steps_per_s']:.3g} steps/s")
                if row["median_s"] > config.max_call_s:
                    stopped["native"] = f"time budget: {row['median_s']:.2f} s per call at N={n}"
        if "mjx" in first:
            out["agreement"] = _agreement(task, first, native, floor)
    finally:
        native.close()
    out["stopped"] = stopped
    return out


def _agreement(task, first: dict, native, floor) -> dict:
    """How closely the baselines compute the same function as the MJX rollout (same controls)."""
    controls, mjx_compiled = first["mjx"]
    cost, feasible = (np.asarray(x) for x in mjx_compiled(controls))
    result = {"N": int(controls.shape[0]), "mjx_feasible_fraction": float(feasible.mean())}

    def compare(name, other_cost, other_feasible):
        both = feasible & np.asarray(other_feasible)
        rel = np.abs(np.asarray(other_cost)[both] - cost[both]) / np.maximum(np.abs(cost[both]), 1e-12)
        result[name] = {
            "feasibility_agreement": float(np.mean(np.asarray(other_feasible) == feasible)),
            "max_relative_cost_difference": float(rel.max()) if rel.size else None,
        }

    if floor is not None and "floor" in first:
        compare("floor", *first["floor"][1](controls))
        u = np.asarray(controls, np.float64)
        compare("native", *native.score(native.states(native.full_controls(u)), u, floor))
    return result


def _planner(task, n: int, iterations: int, **overrides):
    from mjx_mppi.planner import Planner, PlannerConfig

    family = overrides.pop("family", None)
    rollout = overrides.pop("rollout", None)
    # Every constant step-size policy does the same work per iteration (eta is an array in the
    # state); "mppi" skips the Hessian rollout that "lipschitz" needs before the first plan.
    config = PlannerConfig.for_task(task, num_samples=n, iterations=iterations, tolerance=0.0, step_size="mppi", **overrides)
    return Planner(task, config, family=family, rollout=rollout)


def time_update(planner, config: BenchConfig, donate: bool = False) -> dict:
    """One planner iteration, chained (each call continues from the last one's state)."""
    update = jax.jit(planner._update, donate_argnums=0) if donate else planner.update
    state = planner.initial_state()
    compiled, compile_s = compile_timed(update, state)
    holder = [compiled(state)[0]]

    def call():
        holder[0], info = compiled(holder[0])
        return holder[0], info

    return {**time_calls(call, config), "compile_s": compile_s, "kernels": kernel_count(compiled)}


def time_plan(planner, config: BenchConfig) -> dict:
    """One K-iteration plan (``optimize``: the K-loop in one program) from the same start."""
    state = planner.initial_state()
    compiled, compile_s = compile_timed(planner.optimize, state)
    return {**time_calls(lambda: compiled(state), config), "compile_s": compile_s}


def bench_planner(task, config: BenchConfig, log) -> list[dict]:
    rows = []
    for n in config.planner_sizes:
        planner = _planner(task, n, config.iterations)
        update = time_update(planner, config)
        plan = time_plan(planner, config)
        rows.append({"N": n, "horizon": task.horizon, "K": config.iterations, "iteration": update, "plan": plan})
        log(f"  {task.name:18s} N={n:6d} iteration {update['median_s'] * 1e3:8.3f} ms (compile {update['compile_s']:.1f} s)"
            f"  K={config.iterations} plan {plan['median_s'] * 1e3:8.3f} ms (compile {plan['compile_s']:.1f} s)")
    return rows


def _mpc_planner(task, method: str):
    """The planner of one row of the paper's Table 1 (N and sigma from the task file)."""
    from mjx_mppi import families

    if method == "Log-MPPI":
        nln = getattr(families, "LogNormalMixtureFamily", None)
        if nln is None:
            raise RuntimeError("mjx_mppi.families has no LogNormalMixtureFamily")
        sigma = float(np.mean(task.planner_defaults.get("sigma", 1.0)))
        # sigma_ln = 0.5: the benchmark needs the NLN's work per iteration, not tuned tails.
        family = nln.with_variance(sigma, 0.5, task.horizon, task.nu, task.planner_defaults.get("antithetic", True))
        return _planner(task, task.planner_defaults.get("num_samples", 1024), 1, family=family)
    k = int(re.search(r"K=(\d+)", method).group(1))
    return _planner(task, task.planner_defaults.get("num_samples", 1024), k)


@contextlib.contextmanager
def persistent_cache(directory: str):
    """JAX's persistent compilation cache in ``directory`` for the duration (then restored)."""
    from jax.experimental.compilation_cache import compilation_cache

    old = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    compilation_cache.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_compilation_cache_dir", old[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old[1])
        compilation_cache.reset_cache()


def bench_mpc(task, config: BenchConfig, log) -> list[dict]:
    """Closed-loop Dubins episodes: wall time per episode and per MPC step.

    ``run_mpc`` with the MJX plant compiles its episode on every call; a persistent
    compilation cache (fresh for this run) makes the second and later seeds load it instead,
    so ``first_compile_s`` is a cold compile and the others show the cache.
    """
    with tempfile.TemporaryDirectory() as cache, persistent_cache(cache):
        return _bench_mpc(task, config, log)


def _bench_mpc(task, config: BenchConfig, log) -> list[dict]:
    from mjx_mppi.mpc import MpcConfig, run_mpc

    rows = []
    for method in config.mpc_methods:
        try:
            planner = _mpc_planner(task, method)
        except Exception as exc:  # noqa: BLE001
            rows.append({"method": method, "error": _error(exc)})
            continue
        for plant in config.mpc_plants:
            mpc_config = MpcConfig.for_task(task, plant=plant)
            runs = []
            try:
                for seed in config.mpc_seeds:
                    result = run_mpc(planner, mpc_config, seed=seed)
                    runs.append({
                        "seed": seed, "steps": result.steps, "success": bool(result.success),
                        "wall_time_s": result.wall_time, "compile_time_s": result.compile_time,
                        "time_per_step_s": result.wall_time / max(result.steps, 1),
                        "mean_acceptance": float(np.mean(result.acceptance)) if result.steps else 0.0,
                        "average_plan_cost": float(np.mean(result.plan_cost)) if result.steps else None,
                    })
            except Exception as exc:  # noqa: BLE001
                rows.append({"method": method, "plant": plant, "error": _error(exc), "runs": runs})
                continue
            row = {
                "method": method, "plant": plant, "N": planner.config.num_samples, "K": planner.config.iterations,
                "runs": runs,
                "wall_time_s": statistics.median(r["wall_time_s"] for r in runs),
                "time_per_step_s": statistics.median(r["time_per_step_s"] for r in runs),
                "steps": statistics.median(r["steps"] for r in runs),
                "successes": sum(r["success"] for r in runs),
                "first_compile_s": runs[0]["compile_time_s"],
                "later_compile_s": statistics.median(r["compile_time_s"] for r in runs[1:]) if len(runs) > 1 else None,
                "paper_runtime_s": PAPER_RUNTIME_S.get(method),
            }
            rows.append(row)
            log(f"  {method:14s} {plant:6s} {row['wall_time_s']:7.3f} s/episode  {row['time_per_step_s'] * 1e3:8.3f} ms/step"
                f"  ({row['steps']:.0f} steps, compile {row['first_compile_s']:.1f} s)")
    return rows


def bench_scaling(task, config: BenchConfig, planner_rows: list[dict], log) -> dict:
    """Planner iteration time against N (Dubins, T as in the task) and against T."""
    known = {(r["N"], r["horizon"]): r["iteration"] for r in planner_rows}
    by_n = []
    for n in config.sizes:
        if (n, task.horizon) in known:
            timing = known[(n, task.horizon)]
        else:
            try:
                timing = time_update(_planner(task, n, 1), config)
            except Exception as exc:  # noqa: BLE001
                by_n.append({"N": n, "error": "out of memory" if _is_oom(exc) else _error(exc)})
                break
            known[(n, task.horizon)] = timing
        by_n.append({"N": n, "horizon": task.horizon, **timing})
        log(f"  scaling N={n:7d} T={task.horizon:3d} {timing['median_s'] * 1e3:9.3f} ms")
        if timing["median_s"] > config.max_call_s:
            break
    by_t = []
    for n in config.scaling_sizes:
        for horizon in config.scaling_horizons:
            if (n, horizon) in known:
                timing = known[(n, horizon)]
            else:
                timing = time_update(_planner(dataclasses.replace(task, horizon=horizon), n, 1), config)
            by_t.append({"N": n, "horizon": horizon, **timing})
            log(f"  scaling N={n:7d} T={horizon:3d} {timing['median_s'] * 1e3:9.3f} ms")
    return {"by_N": by_n, "by_T": by_t, "latency_bound": latency_knee(by_n)}


def latency_knee(rows: list[dict]) -> dict | None:
    """Where the device stops being latency-bound: the largest N whose iteration takes under
    twice the smallest N's, and the N from which per-sample time is within 2x of its minimum."""
    rows = [r for r in rows if "median_s" in r]
    if len(rows) < 2:
        return None
    base = rows[0]["median_s"]
    flat = max(r["N"] for r in rows if r["median_s"] < 2 * base)
    per_sample = [r["median_s"] / r["N"] for r in rows]
    best = min(per_sample)
    saturated = next(r["N"] for r, p in zip(rows, per_sample) if p <= 2 * best)
    return {"flat_until_N": flat, "throughput_within_2x_from_N": saturated, "best_per_sample_s": best}


# -- profile --------------------------------------------------------------------------------------

PROFILE_STAGES = (
    "kinematics", "com_pos", "crb", "factor_m", "transmission", "fwd_position",
    "fwd_velocity", "fwd_actuation", "fwd_acceleration", "implicit", "forward", "step",
    "obstacle_distance",
)
"""The pieces of ``mjx.step`` (implicitfast: forward = fwd_position, fwd_velocity, fwd_actuation,
fwd_acceleration; then implicit), each timed alone on a batch of N states, and the rollout's
closed-form obstacle distance (``collision.make_min_distance``). No MJX collision pass runs:
task models with obstacles have contacts off (``collision.prepare_collision_model``)."""


def _written_fields(stage, data):
    """``stage`` returning only the output leaves it computes, not those it passes through
    unchanged (found in its jaxpr), so a stage timed alone pays no copies of untouched fields."""
    jaxpr = jax.make_jaxpr(stage)(data).jaxpr
    inputs = set(jaxpr.invars)
    keep = [i for i, var in enumerate(jaxpr.outvars) if not (hasattr(var, "aval") and not hasattr(var, "val") and var in inputs)]
    return lambda d: [jax.tree.leaves(stage(d))[i] for i in keep]


def bench_profile(task, config: BenchConfig, floor, log) -> list[dict]:
    """Where one MJX step's time goes: each stage alone, vmapped over N states, against one
    step of the floor and a whole T-step rollout (the scan's own cost is the difference)."""
    from mujoco import mjx

    model = task.mjx_model
    dtype = jnp.result_type(float)
    rows = []
    for n in config.profile_sizes:
        qpos = jnp.asarray(task.qpos0, dtype) + 0.1 * jax.random.normal(jax.random.key(2), (n, task.mj_model.nq), dtype)
        template = mjx.make_data(model)
        ctrl = jnp.broadcast_to(jnp.asarray(task.ctrl_fixed, dtype), (n, task.mj_model.nu))
        # Stages read what the stages before them wrote: start from states after one forward pass.
        data = jax.jit(jax.vmap(lambda q, u: mjx.forward(model, template.replace(qpos=q, ctrl=u))))(qpos, ctrl)
        row: dict[str, Any] = {"N": n, "stages": {}}
        for stage in PROFILE_STAGES:
            if stage == "obstacle_distance" and task.obstacles is None:
                continue
            try:
                if stage == "obstacle_distance":
                    from mjx_mppi import collision

                    jitted = jax.jit(jax.vmap(collision.make_min_distance(task.mj_model, task.obstacles)))
                else:
                    jitted = jax.jit(_written_fields(jax.vmap(lambda d, fn=getattr(mjx, stage): fn(model, d)), data))
                compiled, compile_s = compile_timed(jitted, data)
                timing = time_calls(lambda: compiled(data), config)
                row["stages"][stage] = {**timing, "compile_s": compile_s, "kernels": kernel_count(compiled),
                                        "bytes_accessed": bytes_accessed(compiled)}
            except Exception as exc:  # noqa: BLE001
                row["stages"][stage] = {"error": _error(exc)}
        if floor is not None:
            floor_fn = _scored_rollout(floor.make_floor(dataclasses.replace(task, horizon=1)), task)
            one = _controls(dataclasses.replace(task, horizon=1), n)
            compiled, _ = compile_timed(floor_fn, one)
            row["floor_one_step"] = time_calls(lambda: compiled(one), config)
        rows.append(row)
        stages = "  ".join(f"{k} {v['median_s'] * 1e6:.0f}" for k, v in row["stages"].items() if "median_s" in v)
        log(f"  profile N={n}: (us) {stages}")
    return rows


# -- levers -----------------------------------------------------------------------------------------


@contextlib.contextmanager
def unrolled_rollout_scan():
    """Prototype of a rollout.py change: ``lax.scan(..., unroll=True)`` over the horizon, so
    the T steps are one straight-line program (no while loop, one launch sequence)."""
    original = jax.lax.scan

    def scan(*args, **kwargs):
        if sys._getframe(1).f_globals.get("__name__") == "mjx_mppi.rollout":
            kwargs.setdefault("unroll", True)
        return original(*args, **kwargs)

    jax.lax.scan = scan
    try:
        yield
    finally:
        jax.lax.scan = original


@contextlib.contextmanager
def no_curvature_diagnostic():
    """Prototype of a planner.py change: skip the per-iteration ``L_hat`` diagnostic (an (m, m)
    tilted covariance and ``eigvalsh``) unless the adaptive step needs it."""
    from mjx_mppi import planner

    original = planner._MAX_CURVATURE_DIAGNOSTIC_DIM
    planner._MAX_CURVATURE_DIAGNOSTIC_DIM = 0
    try:
        yield
    finally:
        planner._MAX_CURVATURE_DIAGNOSTIC_DIM = original


def lean_mjx_task(task):
    """The task on a model with the MJX work these scenes never need switched off: passive
    forces (springs, dampers: none in these scenes), gravity (zero here), sensors (none), and
    solver iterations cut to 1 (the solver never runs: constraints are disabled, so there are
    no constraint rows)."""
    import mujoco

    model = copy.deepcopy(task.mj_model)
    bits = mujoco.mjtDisableBit
    model.opt.disableflags |= int(bits.mjDSBL_SPRING) | int(bits.mjDSBL_DAMPER) | int(bits.mjDSBL_GRAVITY) | int(bits.mjDSBL_SENSOR)
    model.opt.iterations = 1
    model.opt.ls_iterations = 1
    return dataclasses.replace(task, mj_model=model)


LEVERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "baseline": ("the library as it is", ()),
    "unroll_scan": ("rollout scan unrolled over T (rollout.py change)", ("unroll",)),
    "no_curvature_diagnostic": ("no per-iteration L_hat eigvalsh (planner.py change)", ("nocurv",)),
    "mjx_options": ("springs, dampers, gravity, sensors off; solver iterations 1 (MJCF options)", ("lean",)),
    "donate_state": ("planner state donated to the jitted update", ("donate",)),
    "all": ("unroll_scan + no_curvature_diagnostic + mjx_options", ("unroll", "nocurv", "lean")),
    "shard_batch": ("samples split over the process's devices (PlannerConfig(shard_samples=True), the CLI's CPU default)", ("shard",)),
}


def _sample_sharding():
    """Samples split along their first axis over every device of this process."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    return NamedSharding(Mesh(np.array(jax.devices()), ("samples",)), PartitionSpec("samples"))


def bench_levers(task, config: BenchConfig, log) -> list[dict]:
    """Each lever's rollout (N = lever_rollout_size), iteration and K-plan (N = 1024) times."""
    from mjx_mppi.rollout import make_rollout

    rows = []
    reference = None
    n_plan = min(1024, max(config.planner_sizes))
    controls = _controls(task, config.lever_rollout_size)
    for name in config.levers:
        description, parts = LEVERS[name]
        row: dict[str, Any] = {"lever": name, "description": description}
        try:
            lever_task = lean_mjx_task(task) if "lean" in parts else task
            with contextlib.ExitStack() as stack:
                if "unroll" in parts:
                    stack.enter_context(unrolled_rollout_scan())
                if "nocurv" in parts:
                    stack.enter_context(no_curvature_diagnostic())
                batched = make_rollout(lever_task).batched
                inputs = controls
                if "shard" in parts:
                    inputs = jax.device_put(controls, _sample_sharding())
                fn = _scored_rollout(batched, lever_task)
                compiled, compile_s = compile_timed(fn, inputs)
                planner = _planner(lever_task, n_plan, config.iterations, shard_samples="shard" in parts)
                iteration = time_update(planner, config, donate="donate" in parts)
                plan = time_plan(planner, config) if name in ("baseline", "all", "shard_batch") else None
            rollout = _row(config.lever_rollout_size, task.horizon, time_calls(lambda: compiled(inputs), config), compile_s)
            rollout["kernels"] = kernel_count(compiled)
            rollout["bytes_accessed"] = bytes_accessed(compiled)
            cost, feasible = (np.asarray(x) for x in compiled(inputs))
            if reference is None:
                reference = (cost, feasible)
            finite = np.isfinite(reference[0])
            if jax.default_backend() == "cpu" and "shard" in parts:
                # The CPU target compares the iteration with native mujoco.rollout of the same
                # N rollouts: timed here, in the same process and minute, since this shared
                # machine's speed drifts by tens of percent between sections.
                native = NativeRollout(lever_task, config.native_threads)
                try:
                    full = native.full_controls(np.asarray(_controls(task, n_plan), np.float64))
                    row["native_rollout"] = _row(n_plan, task.horizon, time_calls(lambda: native.states(full), config))
                finally:
                    native.close()
            row.update(
                rollout=rollout, iteration=iteration, plan=plan,
                max_cost_difference_vs_first=float(np.max(np.abs(cost[finite] - reference[0][finite]), initial=0.0)),
                feasibility_agreement_vs_first=float(np.mean(feasible == reference[1])),
            )
            log(f"  lever {name:24s} rollout N={config.lever_rollout_size} {rollout['median_s'] * 1e3:8.3f} ms"
                f"  iteration N={n_plan} {iteration['median_s'] * 1e3:8.3f} ms"
                + (f"  K={config.iterations} plan {plan['median_s'] * 1e3:8.3f} ms" if plan else ""))
        except Exception as exc:  # noqa: BLE001
            row["error"] = _error(exc)
            log(f"  lever {name}: {row['error']}")
        rows.append(row)
    return rows


def bench_xla_flags(config: BenchConfig, log, on_row: Callable[[list[dict]], None] = lambda rows: None) -> list[dict]:
    """The levers' baseline and ``all`` rows in a child process per XLA_FLAGS variant;
    ``on_row(rows)`` after each child, so a run cut short keeps the children done."""
    rows = []
    for name in config.xla_flag_variants:
        flags, levers = XLA_FLAG_VARIANTS[name]
        flags = flags.format(cores=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count())
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "child.json"
            argv = [sys.executable, "-m", "mjx_mppi.bench", "--sections", "levers", "--levers", levers,
                    "--lever-rollout-size", str(config.lever_rollout_size), "--iterations", str(config.iterations),
                    "--planner-sizes", ",".join(map(str, config.planner_sizes)), "--json", str(out), "--quiet", "--no-xla-flags"]
            env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()}
            t0 = time.perf_counter()
            proc = subprocess.run(argv, env=env, capture_output=True, text=True)
            row: dict[str, Any] = {"variant": name, "xla_flags": flags, "process_s": time.perf_counter() - t0}
            if proc.returncode == 0 and out.is_file():
                row["levers"] = json.loads(out.read_text()).get("levers", [])
                for lever in row["levers"]:
                    if "iteration" in lever:
                        log(f"  XLA_FLAGS {name:36s} {lever['lever']:8s} rollout {lever['rollout']['median_s'] * 1e3:8.3f} ms"
                            f"  iteration {lever['iteration']['median_s'] * 1e3:8.3f} ms")
            else:
                row["error"] = (proc.stderr or proc.stdout)[-600:]
                log(f"  XLA_FLAGS {name}: failed ({row['error'][-200:]})")
        rows.append(row)
        on_row(rows)
    return rows


def bench_cache(log, task: str = "dubins_car") -> dict:
    """The CLI's first plan in fresh processes: no cache, a cold cache, then a warm one."""
    code = (
        "import json, sys, time; t = time.perf_counter(); from mjx_mppi.cli import main; "
        "rc = main(['plan', sys.argv[1], '--quiet', '--json', sys.argv[2]]); "
        "print(json.dumps({'process_s': time.perf_counter() - t, 'rc': rc}))"
    )
    result = {"task": task}
    with tempfile.TemporaryDirectory() as tmp:
        for label, cache in (("no_cache", None), ("cold_cache", tmp), ("warm_cache", tmp)):
            env = dict(os.environ)
            env.pop("JAX_COMPILATION_CACHE_DIR", None)
            # The CLI turns on its own cache (~/.cache/mjx_mppi/jax) unless told where or "off":
            # without this, every row would read the user's warm cache.
            env["MJX_MPPI_COMPILATION_CACHE"] = "off" if cache is None else cache
            summary = Path(tmp) / f"{label}.json"
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-c", code, task, str(summary)], env=env, capture_output=True, text=True)
            entry: dict[str, Any] = {"wall_s": time.perf_counter() - t0}
            if proc.returncode == 0 and summary.is_file():
                entry["plan_wall_time_s"] = json.loads(summary.read_text())["wall_time_s"]
                entry.update(json.loads(proc.stdout.strip().splitlines()[-1]))
            else:
                entry["error"] = (proc.stderr or proc.stdout)[-400:]
            result[label] = entry
            log(f"  cache {label:10s} {entry.get('process_s', float('nan')):6.2f} s in process,"
                f" plan (compile + run) {entry.get('plan_wall_time_s', float('nan')):6.2f} s")
    return result


# -- targets, tables, figure ---------------------------------------------------------------------


def _find(rows, **match):
    return next((r for r in rows or [] if all(r.get(k) == v for k, v in match.items()) and "error" not in r), None)


def targets(results: dict) -> list[dict]:
    """The issue's targets, evaluated on this run's numbers."""
    out = []
    rollouts = results.get("rollouts", {}).get("dubins_car", {})
    gpu = results.get("machine", {}).get("backend") == "gpu"
    n_big = max((r["N"] for r in rollouts.get("mjx", []) if "median_s" in r), default=None)
    if n_big:
        mjx_row, floor_row = _find(rollouts["mjx"], N=n_big), _find(rollouts.get("floor"), N=n_big)
        if floor_row:
            ratio = mjx_row["median_s"] / floor_row["median_s"]
            out.append({"target": f"Dubins rollouts at N = {n_big} within 5x of the JAX floor", "value": f"{ratio:.1f}x",
                        "met": ratio <= 5, "applies": gpu and n_big == 131072})
    planner = results.get("planner", {}).get("dubins_car", [])
    row = _find(planner, N=1024)
    if row:
        t = row["iteration"]["median_s"]
        out.append({"target": "one iteration at N = 1024, T = 20 under 1 ms", "value": f"{t * 1e3:.3f} ms", "met": t < 1e-3, "applies": gpu})
        p = row["plan"]["median_s"]
        out.append({"target": f"K = {row['K']} plan at 100 Hz (under 10 ms)", "value": f"{p * 1e3:.2f} ms ({1 / p:.0f} Hz)", "met": p < 1e-2, "applies": gpu})
        native = _find(rollouts.get("native"), N=1024)
        if native:
            # The CLI's CPU default: one XLA host device per core, samples sharded across them,
            # compared with native timed in the same child process (paired, see bench_levers).
            how, reference = "one device", native["median_s"]
            for variant in results.get("xla_flags", []):
                lever = _find(variant.get("levers", []), lever="shard_batch")
                if lever and "iteration" in lever and "native_rollout" in lever:
                    t, reference = lever["iteration"]["median_s"], lever["native_rollout"]["median_s"]
                    how = f"{variant['xla_flags'].split('=')[-1]} host devices, samples sharded, native timed beside it"
            out.append({"target": "CPU: iteration no slower than native mujoco.rollout of the same rollouts",
                        "value": f"{t * 1e3:.1f} ms ({how}) vs {reference * 1e3:.1f} ms", "met": t <= reference, "applies": not gpu})
    for row in results.get("mpc", []):
        if "wall_time_s" in row and row.get("paper_runtime_s"):
            out.append({"target": f"{row['method']} episode ({row['plant']} plant) under a tenth of the paper's {row['paper_runtime_s']} s",
                        "value": f"{row['wall_time_s']:.3f} s", "met": row["wall_time_s"] < row["paper_runtime_s"] / 10, "applies": gpu})
    return out


def _ms(x):
    return "" if x is None else f"{x * 1e3:.3f}" if x < 1 else f"{x * 1e3:.0f}"


def _rate(x):
    return "" if x is None else f"{x / 1e6:.3g}"


def markdown(results: dict) -> str:
    """The run as markdown tables (the block written into docs/BENCHMARKS.md)."""
    m = results["machine"]
    v = m["versions"]
    lines = [
        f"Run {m['date']} on **{m['device']}** ({m['backend']}, {m['device_count']} device(s)); host CPU {m['cpu']}, "
        f"{m['cpu_cores']} cores. {m['dtype']}; jax {v.get('jax')}, jaxlib {v.get('jaxlib')}, mujoco {v.get('mujoco')}, "
        f"mujoco-mjx {v.get('mujoco-mjx')}, numpy {v.get('numpy')}, Python {v.get('python')}. "
        f"XLA_FLAGS: `{m['xla_flags'] or '(none)'}`. Median of repeated calls after a warm-up call, device synchronised.",
        "",
    ]
    for name, r in results.get("rollouts", {}).items():
        if "error" in r:
            lines += [f"Rollouts, {name}: failed: {r['error']}", ""]
            continue
        lines += [
            f"**Rollout throughput, {name}** (T = {r['horizon']}; cost + feasibility per sample; native = C MuJoCo on "
            f"{r['native_threads']} threads, states only, numpy scoring timed once beside it)",
            "",
            "| N | MJX ms | MJX Msteps/s | floor ms | floor Msteps/s | MJX / floor | native ms | native Msteps/s | native scoring ms | MJX compile s |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for n in sorted({row["N"] for key in ("mjx", "floor", "native") for row in r.get(key, [])}):
            a, f, c = _find(r["mjx"], N=n), _find(r.get("floor"), N=n), _find(r.get("native"), N=n)
            err = next((row["error"][:60] for key in ("mjx", "floor") for row in r.get(key, []) if row["N"] == n and "error" in row), "")
            cells = [
                str(n), _ms(a and a["median_s"]) or err, _rate(a and a["sample_steps_per_s"]),
                _ms(f and f["median_s"]), _rate(f and f["sample_steps_per_s"]),
                f"{a['median_s'] / f['median_s']:.1f}x" if a and f else "",
                _ms(c and c["median_s"]), _rate(c and c["sample_steps_per_s"]), _ms(c and c.get("score_s")),
                f"{a['compile_s']:.1f}" if a else "",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        ag = r.get("agreement") or {}
        parts = [f"{k}: feasibility agrees on {100 * ag[k]['feasibility_agreement']:.1f}% of {ag['N']} samples, cost within "
                 f"{ag[k]['max_relative_cost_difference']:.1e} (relative)" for k in ("floor", "native") if k in ag and ag[k]["max_relative_cost_difference"] is not None]
        if parts:
            lines += ["", "Same function? " + "; ".join(parts) + "."]
        lines.append("")
    for name, rows in results.get("planner", {}).items():
        if isinstance(rows, dict):
            lines += [f"Planner, {name}: failed: {rows['error']}", ""]
            continue
        lines += [
            f"**Planner latency, {name}** (one iteration = sample, N + 1 rollouts, weights, update; chained calls)",
            "",
            "| N | T | iteration ms | compile s | K | K-plan ms | plans/s | compile s |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for row in rows:
            it, plan = row["iteration"], row["plan"]
            lines.append(f"| {row['N']} | {row['horizon']} | {_ms(it['median_s'])} | {it['compile_s']:.1f} | {row['K']} | "
                         f"{_ms(plan['median_s'])} | {1 / plan['median_s']:.0f} | {plan['compile_s']:.1f} |")
        lines.append("")
    for section in ("mpc", "levers", "profile", "xla_flags", "scaling", "cache"):
        if isinstance(results.get(section), dict) and "error" in results[section]:
            lines += [f"Section {section} failed: {results[section]['error']}", ""]
    if isinstance(results.get("mpc"), list):
        lines += [
            "**Dubins closed loop** (N = 1024; median over seeds; episode time excludes compilation)",
            "",
            "| method | plant | steps | reached goal | episode s | ms / MPC step | first compile s | paper s | paper / ours |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for row in results["mpc"]:
            if "error" in row:
                lines.append(f"| {row['method']} | {row.get('plant', '')} | failed: {row['error'][:120]} | | | | | | |")
                continue
            paper = row.get("paper_runtime_s")
            ratio = f"{paper / row['wall_time_s']:.0f}x" if paper else ""
            lines.append(f"| {row['method']} | {row['plant']} | {row['steps']:.0f} | {row['successes']}/{len(row['runs'])} | "
                         f"{row['wall_time_s']:.3f} | {_ms(row['time_per_step_s'])} | {row['first_compile_s']:.1f} | {paper or ''} | {ratio} |")
        lines.append("")
    scaling = results.get("scaling")
    if scaling and "by_N" in scaling:
        lines += ["**Scaling of one Dubins iteration**", "", "| N | T | iteration ms | per sample-step ns |", "|---:|---:|---:|---:|"]
        for row in scaling["by_N"] + scaling["by_T"]:
            if "median_s" in row:
                lines.append(f"| {row['N']} | {row['horizon']} | {_ms(row['median_s'])} | {row['median_s'] / (row['N'] * row['horizon']) * 1e9:.2f} |")
        knee = scaling.get("latency_bound")
        if knee:
            lines += ["", f"Latency-bound (iteration under 2x the smallest N's) up to N = {knee['flat_until_N']}; per-sample "
                      f"time within 2x of its best from N = {knee['throughput_within_2x_from_N']}."]
        lines.append("")
    recovered = results.get("levers_log")
    if recovered:
        lines += [recovered["note"], "", "```", *recovered["lines"], "```", ""]
    levers = results.get("levers")
    if isinstance(levers, list) and levers:
        lines += [
            "**Levers** (Dubins; each row alone against the baseline; outputs compared with the first row)",
            "",
            "| lever | rollout N | rollout ms | kernels | iteration ms (N = 1024) | K-plan ms | rollout compile s | max cost diff | feasible agree |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for row in levers:
            if "error" in row:
                lines.append(f"| {row['lever']} | failed: {row['error'][:120]} | | | | | | | |")
                continue
            ro, it, plan = row["rollout"], row["iteration"], row.get("plan")
            lines.append(f"| {row['lever']}: {row['description']} | {ro['N']} | {_ms(ro['median_s'])} | {ro.get('kernels') or ''} | "
                         f"{_ms(it['median_s'])} | {_ms(plan and plan['median_s'])} | {ro['compile_s']:.1f} | "
                         f"{row['max_cost_difference_vs_first']:.1e} | {100 * row['feasibility_agreement_vs_first']:.1f}% |")
        lines.append("")
    profile = results.get("profile")
    if isinstance(profile, list) and profile:
        sizes = [row["N"] for row in profile]
        lines += ["**Where an MJX step's time goes** (Dubins; each stage alone, one jitted call on N states of "
                  "mjx.Data: us per call, an upper bound, since a lone call costs more than the same work inside the rollout's "
                  "loop; kernels = static count; MB = XLA's estimate of bytes read + written)", "",
                  "| stage | " + " | ".join(f"N = {n} us | kernels | MB" for n in sizes) + " |", "|---|" + "---:|---:|---:|" * len(sizes)]
        for stage in PROFILE_STAGES:
            cells = []
            for row in profile:
                st = row["stages"].get(stage, {})
                mb = st.get("bytes_accessed")
                cells += [f"{st['median_s'] * 1e6:.0f}" if "median_s" in st else "failed", str(st.get("kernels") or ""),
                          f"{mb / 1e6:.1f}" if mb else ""]
            lines.append(f"| {stage} | " + " | ".join(cells) + " |")
        cells = []
        for row in profile:
            f = row.get("floor_one_step")
            cells += [f"{f['median_s'] * 1e6:.0f}" if f else "", "", ""]
        lines += ["| floor: one step + scoring | " + " | ".join(cells) + " |", ""]
    flags = results.get("xla_flags")
    if isinstance(flags, list) and flags:
        lines += ["**XLA_FLAGS variants** (child process each; native = `mujoco.rollout` of the iteration's N rollouts, timed in the same child)", "",
                  "| flags | lever | rollout ms | iteration ms | K-plan ms | native ms | rollout compile s |",
                  "|---|---|---:|---:|---:|---:|---:|"]
        for row in flags:
            if "error" in row:
                lines.append(f"| `{row['xla_flags']}` | failed | | | | | |")
                continue
            for lever in row["levers"] if isinstance(row["levers"], list) else []:
                if "rollout" in lever:
                    plan, native = lever.get("plan"), lever.get("native_rollout")
                    lines.append(f"| `{row['xla_flags']}` | {lever['lever']} | {_ms(lever['rollout']['median_s'])} | "
                                 f"{_ms(lever['iteration']['median_s'])} | {_ms(plan and plan['median_s'])} | "
                                 f"{_ms(native and native['median_s'])} | {lever['rollout']['compile_s']:.1f} |")
        lines.append("")
    cache = results.get("cache")
    if cache and "task" in cache:
        lines += [f"**First plan from the CLI** (`mjx-mppi plan {cache['task']}` in a fresh process; persistent compilation cache via "
                  "MJX_MPPI_COMPILATION_CACHE: off, then a new empty folder, then the same folder again)", "", "| cache | process s | plan s (compile + run) |", "|---|---:|---:|"]
        for label in ("no_cache", "cold_cache", "warm_cache"):
            e = cache.get(label, {})
            lines.append(f"| {label.replace('_', ' ')} | {e.get('process_s', float('nan')):.2f} | {e.get('plan_wall_time_s', float('nan')):.2f} |")
        lines.append("")
    goals = results.get("targets") or targets(results)
    if goals:
        lines += ["**Targets**", "", "| target | this run | met |", "|---|---:|---|"]
        for g in goals:
            verdict = ("yes" if g["met"] else "**no**") if g["applies"] else ("(yes)" if g["met"] else "(no)") + " not this machine's target"
            lines.append(f"| {g['target']} | {g['value']} | {verdict} |")
        lines.append("")
    return "\n".join(lines)


def write_markdown_block(path: Path, label: str, text: str) -> None:
    """Replace (or append) the block between ``<!-- bench:LABEL:begin/end -->`` markers."""
    begin, end = f"<!-- bench:{label}:begin -->", f"<!-- bench:{label}:end -->"
    body = f"{begin}\n{text.rstrip()}\n{end}"
    old = path.read_text() if path.is_file() else "# Benchmarks\n"
    if begin in old and end in old:
        new = old[: old.index(begin)] + body + old[old.index(end) + len(end):]
    else:
        new = old.rstrip() + "\n\n" + body + "\n"
    path.write_text(new)


def plot_scaling(results_list: list[dict], path: Path) -> None:
    """Log-log iteration time against N and against T, one line per run (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_n, ax_t) = plt.subplots(1, 2, figsize=(11, 5.4))
    for results in results_list:
        scaling = results.get("scaling") or {}
        device = results["machine"]["device"]
        rows = [r for r in scaling.get("by_N", []) if "median_s" in r]
        if rows:
            ax_n.loglog([r["N"] for r in rows], [r["median_s"] * 1e3 for r in rows], "o-", label=f"iteration, {device}")
        rollouts = results.get("rollouts", {}).get("dubins_car", {})
        for key, style, name in (("mjx", "s:", "MJX rollout"), ("floor", "x--", "JAX floor rollout")):
            pts = [r for r in rollouts.get(key, []) if "median_s" in r]
            if pts:
                ax_n.loglog([r["N"] for r in pts], [r["median_s"] * 1e3 for r in pts], style, label=f"{name}, {device}")
        for n in sorted({r["N"] for r in scaling.get("by_T", [])}):
            pts = [r for r in scaling["by_T"] if r["N"] == n and "median_s" in r]
            ax_t.loglog([r["horizon"] for r in pts], [r["median_s"] * 1e3 for r in pts], "o-", label=f"N = {n}, {device}")
    for ax, xlabel, title in ((ax_n, "samples N", "Dubins, T = 20"), (ax_t, "horizon T", "Dubins")):
        ax.set_xlabel(xlabel)
        ax.set_ylabel("time per call (ms)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -- entry point ----------------------------------------------------------------------------------


def run(config: BenchConfig, *, floor=None, json_path: Path | None = None, log=print) -> dict:
    """Run the configured sections; results are written to ``json_path`` after each one."""
    from mjx_mppi.task import load_task

    results: dict[str, Any] = {"machine": machine_info(), "config": dataclasses.asdict(config)}
    if floor is None:
        results["floor"] = "scripts/jax_floor.py not found: floor baselines skipped"

    def save():
        results["targets"] = targets(results)
        if json_path is not None:
            json_path.write_text(json.dumps(results, indent=1, default=float))

    log(f"device {results['machine']['device']} ({results['machine']['backend']}), host {results['machine']['cpu']}")
    tasks = {name: load_task(name) for name in config.tasks}
    dubins = load_task("dubins_car")
    steps: list[tuple[str, Callable[[], Any]]] = [
        ("rollouts", lambda: {name: _guard(bench_rollouts, task, config, floor, log) for name, task in tasks.items()}),
        ("planner", lambda: {name: _guard(bench_planner, task, config, log) for name, task in tasks.items()}),
        ("mpc", lambda: bench_mpc(dubins, config, log)),
        ("scaling", lambda: bench_scaling(dubins, config, results.get("planner", {}).get("dubins_car") or [], log)),
        ("levers", lambda: bench_levers(dubins, config, log)),
        ("profile", lambda: bench_profile(dubins, config, floor, log)),
        ("xla_flags", lambda: bench_xla_flags(config, log, on_row=lambda rows: (results.__setitem__("xla_flags", rows), save()))),
        ("cache", lambda: bench_cache(log)),
    ]
    for name, step in steps:
        wanted = name in config.sections or (name == "xla_flags" and "levers" in config.sections and config.xla_flag_variants)
        if not wanted:
            continue
        log(f"[{name}]")
        t0 = time.perf_counter()
        try:
            results[name] = step()
        except Exception as exc:  # noqa: BLE001 - a failed section must not lose the others
            results[name] = {"error": _error(exc)}
            log(f"  failed: {results[name]['error']}")
        results.setdefault("section_seconds", {})[name] = time.perf_counter() - t0
        save()
    return results


def _guard(fn, *args):
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001
        return {"error": _error(exc)}


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(",") if x)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mjx-mppi bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", metavar="PATH", help="write the results here (JSON)")
    p.add_argument("--markdown", metavar="PATH", help="write the tables into this markdown file's bench block")
    p.add_argument("--label", help="markdown block label (default: cpu or gpu)")
    p.add_argument("--plot", metavar="PATH", help="write the log-log scaling figure (PNG) here")
    p.add_argument("--from-json", metavar="PATH", nargs="+", help="render --markdown/--plot from earlier results; run nothing")
    p.add_argument("--quick", action="store_true", help="tiny sizes: checks the benchmark runs (smoke test)")
    p.add_argument("--sections", help=f"comma-separated subset of {','.join(BenchConfig.sections)}")
    p.add_argument("--tasks", help="comma-separated bundled tasks of the rollouts and planner sections")
    p.add_argument("--sizes", type=_ints, help="rollout batch sizes N, comma-separated")
    p.add_argument("--planner-sizes", type=_ints, help="planner N, comma-separated")
    p.add_argument("--iterations", type=int, help="K of the timed plan")
    p.add_argument("--levers", help=f"comma-separated subset of {','.join(LEVERS)}")
    p.add_argument("--lever-rollout-size", type=int, help="rollout N of the levers table")
    p.add_argument("--no-xla-flags", action="store_true", help="skip the XLA_FLAGS child processes")
    p.add_argument("--xla-flag-variants", help=f"comma-separated subset of the XLA_FLAGS variants: {' | '.join(XLA_FLAG_VARIANTS)}")
    p.add_argument("--floor", metavar="PATH", help="the floor module (default: scripts/jax_floor.py of this checkout)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def main(argv: list[str] | None = None, *, floor=None) -> int:
    """``mjx-mppi bench``. ``floor``: the floor module, if the caller has it loaded."""
    args = build_parser().parse_args(argv)
    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    if args.from_json:
        runs = [json.loads(Path(p).read_text()) for p in args.from_json]
    else:
        config = BenchConfig.for_backend(jax.default_backend(), quick=args.quick)
        overrides = {
            "sections": tuple(args.sections.split(",")) if args.sections else None,
            "tasks": tuple(args.tasks.split(",")) if args.tasks else None,
            "sizes": args.sizes, "planner_sizes": args.planner_sizes, "iterations": args.iterations,
            "levers": tuple(args.levers.split(",")) if args.levers else None,
            "lever_rollout_size": args.lever_rollout_size,
            "xla_flag_variants": () if args.no_xla_flags else tuple(args.xla_flag_variants.split(",")) if args.xla_flag_variants else None,
        }
        config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})
        unknown = set(config.sections) - set(BenchConfig.sections) | set(config.levers) - set(LEVERS)
        if unknown:
            print(f"mjx-mppi bench: error: unknown section or lever {sorted(unknown)}", file=sys.stderr)
            return 2
        floor = floor if floor is not None else load_floor(args.floor)
        runs = [run(config, floor=floor, json_path=Path(args.json) if args.json else None, log=log)]
        if not args.quiet:
            print(markdown(runs[0]))
    if args.markdown:
        for results in runs:
            write_markdown_block(Path(args.markdown), args.label or results["machine"]["backend"], markdown(results))
    if args.plot:
        plot_scaling(runs, Path(args.plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
