"""Timing with the device synchronised, compile timing, and static counts of compiled programs."""

from __future__ import annotations

import re
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax


def time_calls(call: Callable[[], Any], config) -> dict:
    """Median wall time of ``call()`` with the device synchronised, after one warm-up call.

    Repeats at least ``config.min_repeats`` times and until ``config.min_total_s`` has passed
    (at most ``config.max_repeats``), so microsecond calls get enough samples and slow ones
    few. Returns ``{"median_s", "min_s", "max_s", "repeats"}``.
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
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "repeats": len(times),
    }


def compile_timed(jitted, *args) -> tuple[Any, float]:
    """``jitted.lower(*args).compile()`` and the seconds it took (tracing included)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def is_oom(exc: BaseException) -> bool:
    """Whether ``exc`` is XLA running out of device memory."""
    text = str(exc)
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def error_text(exc: BaseException) -> str:
    """``exc`` as one line of at most about 300 characters, for a result row."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"


def failure(exc: BaseException) -> str:
    """``"out of memory"`` for an OOM, else ``error_text(exc)``."""
    return "out of memory" if is_oom(exc) else error_text(exc)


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


def throughput_row(n: int, horizon: int, timing: dict, compile_s: float | None = None) -> dict:
    """A result row of N rollouts of T = ``horizon`` steps: ``timing`` plus sample-steps per
    second (N * T / median) and, if given, the compile seconds."""
    row = {"N": n, **timing, "sample_steps_per_s": n * horizon / timing["median_s"]}
    if compile_s is not None:
        row["compile_s"] = compile_s
    return row
