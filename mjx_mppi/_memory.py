"""Free memory, and refusing a run whose arrays cannot fit in it, before anything is compiled.

XLA reports an array too large for the device only once the program is compiled and run, as a
traceback from inside JAX (or the operating system kills the process). ``require`` compares an
estimate of what a run needs (``mjx_mppi.core._sizes``) with what is free where it will live and
raises one line naming both and the fix. The free memory is the device allocator's
(``jax.Device.memory_stats``: ``bytes_limit - bytes_in_use``) where the backend reports it
(GPUs), else the host's ``MemAvailable`` from ``/proc/meminfo`` (XLA's CPU devices live in host
memory); where neither can be read nothing is refused. Nothing here imports JAX.
"""

from __future__ import annotations

from mjx_mppi._errors import ConfigError, HyperparameterError

MEMINFO = "/proc/meminfo"


def host_free_bytes() -> int | None:
    """The host's available memory in bytes (``MemAvailable``), None where it cannot be read."""
    try:
        with open(MEMINFO) as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def free_bytes(device=None) -> tuple[int | None, str]:
    """(free bytes, where the number comes from) on ``device`` (a ``jax.Device``; None: the
    host)."""
    stats = device.memory_stats() if device is not None and device.platform != "cpu" else None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(
            stats.get("bytes_in_use", 0)
        ), f"free on {device.platform} device {device.id}"
    return host_free_bytes(), f"available on the host ({MEMINFO} MemAvailable)"


def describe(nbytes: float) -> str:
    """``29.8 GiB``: a byte count for a message."""
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{int(nbytes)} bytes"


def require(
    what: str, needed: float, fix: str, device=None, error: type[ConfigError] = HyperparameterError
) -> None:
    """Raise ``error`` if ``needed`` bytes (an estimate of ``what``) exceed the free memory of
    ``device`` (None: the host); the message names the estimate, the free memory and ``fix``."""
    free, source = free_bytes(device)
    if free is not None and needed > free:
        raise error(
            f"{what} needs about {describe(needed)} (an estimate) but {describe(free)} is "
            f"{source}; {fix}"
        )
