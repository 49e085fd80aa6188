"""``machine_info()``: the date, CPU, device and versions of a run, for JSON records.

Used by the benchmark and by the reproduction scripts (``scripts/reproduce_*.py``,
``scripts/bench_recording.py``, ``scripts/cpu_target_paired.py``).
"""

from __future__ import annotations

import datetime
import os
import platform
from importlib.metadata import version

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi.sim._devices import cpu_cores


def cpu_name() -> str:
    """The host CPU's model name (``/proc/cpuinfo``), else what ``platform`` knows."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        return names[0] if names else cpu
    except OSError:
        return cpu


def versions() -> dict:
    """Versions of Python, jax, jaxlib, numpy, mujoco and mujoco-mjx (None where not installed)."""
    import mujoco

    out = {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
    }
    for dist in ("jaxlib", "mujoco-mjx"):
        try:
            out[dist] = version(dist)
        except Exception:  # noqa: BLE001 - a missing distribution is recorded as None
            out[dist] = None
    return out


def machine_info() -> dict:
    """Date, CPU, device and versions of this run (the ``machine`` record of every result)."""
    device = jax.devices()[0]
    return {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "backend": jax.default_backend(),
        "device": getattr(device, "device_kind", str(device)),
        "device_count": jax.device_count(),
        "cpu": cpu_name(),
        "cpu_cores": cpu_cores(),
        "dtype": str(jnp.result_type(float)),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "versions": versions(),
    }


def device_label(machine: dict) -> str:
    """The device a ``machine_info()`` record ran on, in words: the GPU's kind, or the CPU's model
    and cores."""
    return (
        machine["device"]
        if machine["backend"] != "cpu"
        else f"CPU {machine['cpu']} ({machine['cpu_cores']} cores)"
    )
