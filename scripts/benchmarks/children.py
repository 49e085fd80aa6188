"""Sections measured in child processes: XLA_FLAGS variants (XLA reads its flags once per
process) and the CLI's first plan with a cold and a warm persistent compilation cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mjx_mppi.sim._devices import cpu_cores

from .config import XLA_FLAG_VARIANTS

BENCH_SCRIPT = Path(__file__).resolve().parent.parent / "bench.py"
"""The entry script the XLA_FLAGS children run (``scripts/bench.py``)."""


def child_argv(config, levers: str, out: Path) -> list[str]:
    """The command line of one XLA_FLAGS child: the levers section only, JSON to ``out``."""
    return [
        sys.executable,
        str(BENCH_SCRIPT),
        "--sections",
        "levers",
        "--levers",
        levers,
        "--lever-rollout-size",
        str(config.lever_rollout_size),
        "--iterations",
        str(config.iterations),
        "--planner-sizes",
        ",".join(map(str, config.planner_sizes)),
        "--json",
        str(out),
        "--quiet",
        "--no-xla-flags",
    ]


def run_variant(name: str, config, log) -> dict:
    """The levers of XLA_FLAGS variant ``name`` in a child process with those flags added."""
    flags, levers = XLA_FLAG_VARIANTS[name]
    flags = flags.format(cores=cpu_cores())
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "child.json"
        env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()}
        t0 = time.perf_counter()
        proc = subprocess.run(
            child_argv(config, levers, out), env=env, capture_output=True, text=True
        )
        row: dict[str, Any] = {
            "variant": name,
            "xla_flags": flags,
            "process_s": time.perf_counter() - t0,
        }
        if proc.returncode == 0 and out.is_file():
            row["levers"] = json.loads(out.read_text()).get("levers", [])
        else:
            row["error"] = (proc.stderr or proc.stdout)[-600:]
            log(f"  XLA_FLAGS {name}: failed ({row['error'][-200:]})")
            return row
    for lever in row["levers"]:
        if "iteration" in lever:
            log(
                f"  XLA_FLAGS {name:36s} {lever['lever']:8s} rollout "
                f"{lever['rollout']['median_s'] * 1e3:8.3f} ms"
                f"  iteration {lever['iteration']['median_s'] * 1e3:8.3f} ms"
            )
    return row


def bench_xla_flags(
    config, log, on_row: Callable[[list[dict]], None] = lambda rows: None
) -> list[dict]:
    """The levers of each XLA_FLAGS variant of ``config.xla_flag_variants`` in a child process
    each; ``on_row(rows)`` after each child, so a run cut short keeps the children done."""
    rows = []
    for name in config.xla_flag_variants:
        rows.append(run_variant(name, config, log))
        on_row(rows)
    return rows


CACHE_CHILD = (
    "import json, sys, time; t = time.perf_counter(); from mjx_mppi.cli._main import main; "
    "rc = main(['plan', sys.argv[1], '--quiet', '--json', sys.argv[2]]); "
    "print(json.dumps({'process_s': time.perf_counter() - t, 'rc': rc}))"
)
"""The child of ``bench_cache``: ``mjx-mppi plan TASK --json SUMMARY``, timed from its start."""


def cache_entry(task: str, cache: str | None, summary: Path) -> dict:
    """One fresh process planning ``task`` with the CLI's persistent compilation cache in
    ``cache`` (None: off): process seconds and the plan's wall time (compile + run)."""
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    # The CLI turns on its own cache (~/.cache/mjx_mppi/jax) unless told where or "off":
    # without this, every row would read the user's warm cache.
    env["MJX_MPPI_COMPILATION_CACHE"] = "off" if cache is None else cache
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", CACHE_CHILD, task, str(summary)],
        env=env,
        capture_output=True,
        text=True,
    )
    entry: dict[str, Any] = {"wall_s": time.perf_counter() - t0}
    if proc.returncode == 0 and summary.is_file():
        entry["plan_wall_time_s"] = json.loads(summary.read_text())["wall_time_s"]
        entry.update(json.loads(proc.stdout.strip().splitlines()[-1]))
    else:
        entry["error"] = (proc.stderr or proc.stdout)[-400:]
    return entry


def bench_cache(log, task: str = "dubins_car") -> dict:
    """The CLI's first plan in fresh processes: no cache, a cold cache, then a warm one."""
    result: dict[str, Any] = {"task": task}
    with tempfile.TemporaryDirectory() as tmp:
        for label, cache in (("no_cache", None), ("cold_cache", tmp), ("warm_cache", tmp)):
            entry = cache_entry(task, cache, Path(tmp) / f"{label}.json")
            result[label] = entry
            log(
                f"  cache {label:10s} {entry.get('process_s', float('nan')):6.2f} s in process,"
                f" plan (compile + run) {entry.get('plan_wall_time_s', float('nan')):6.2f} s"
            )
    return result
