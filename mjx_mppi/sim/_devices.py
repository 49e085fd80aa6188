"""Where the planner runs: CPU cores as XLA devices, and when to split samples across them.

XLA's CPU backend runs one vmapped rollout on about one core; giving it one device per core
and sharding the samples along N uses them all (docs/BENCHMARKS.md has the measurements).
The flag must be set before JAX starts its backend, so ``use_every_cpu_core`` is called by
the console entry point and never at import.
"""

from __future__ import annotations

import os
import sys

from mjx_mppi._errors import ConfigError, HyperparameterError

CPU_DEVICES_FLAG = "--xla_force_host_platform_device_count"


def cpu_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def use_every_cpu_core() -> None:
    """Give XLA's CPU backend one device per CPU core (``XLA_FLAGS``), before JAX starts.

    ``$MJX_MPPI_CPU_DEVICES`` sets the count (``1``: leave XLA as it is); an ``XLA_FLAGS``
    that already sets the count wins. Does nothing once JAX is imported (XLA reads its flags
    when the backend starts) or where the backend is a GPU (the flag only shapes the host
    platform). Raises ``ConfigError`` for a malformed ``$MJX_MPPI_CPU_DEVICES``.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if CPU_DEVICES_FLAG in flags or "jax" in sys.modules:
        return
    requested = os.environ.get("MJX_MPPI_CPU_DEVICES", "")
    if requested:
        if not requested.isdigit() or int(requested) < 1:
            raise ConfigError(
                f"MJX_MPPI_CPU_DEVICES must be a whole number >= 1, got {requested!r}"
            )
        count = int(requested)
    else:
        count = cpu_cores()
    if count > 1:
        os.environ["XLA_FLAGS"] = f"{flags} {CPU_DEVICES_FLAG}={count}".strip()


def leave_room_for_warp() -> None:
    """``XLA_PYTHON_CLIENT_PREALLOCATE=false`` before JAX starts, where warp-lang is installed
    and the variable is unset: JAX then takes GPU memory as it needs it instead of 75 % of the
    card at start, which left MuJoCo Warp's CUDA graphs out of memory (the push scene at
    N = 16384, one H100). No effect on a CPU; nothing once JAX is imported."""
    import importlib.util

    if "jax" in sys.modules or "XLA_PYTHON_CLIENT_PREALLOCATE" in os.environ:
        return
    try:
        installed = importlib.util.find_spec("warp") is not None
    except (ImportError, ValueError):  # a finder that refuses it: not usable, so not installed
        installed = False
    if installed:
        os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"


def shard_by_default(num_samples: int) -> bool:
    """Shard N samples when JAX runs on several CPU devices and N divides evenly among them."""
    import jax

    count = jax.device_count()
    return jax.default_backend() == "cpu" and count > 1 and num_samples % count == 0


def sample_shardings(num_samples: int):
    """(sample-axis, replicated) ``NamedSharding`` over all visible devices, for splitting N
    samples across them; ``HyperparameterError`` unless N is a multiple of the device count."""
    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = jax.devices()
    if num_samples % len(devices):
        raise HyperparameterError(
            f"num_samples ({num_samples}) must be a multiple of the {len(devices)} devices "
            "to shard samples across them; change num_samples or drop shard_samples"
        )
    mesh = Mesh(np.array(devices), ("samples",))
    # The state is replicated over the mesh from the start, as every update returns it:
    # a state on one device would make the second call of every program compile again.
    return NamedSharding(mesh, PartitionSpec("samples")), NamedSharding(mesh, PartitionSpec())
