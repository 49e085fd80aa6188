"""The MJX implementation a rollout and the MJX plant step with: ``"jax"`` or ``"warp"``.

``"jax"`` is MJX's generic JAX step (the default; every published result uses it). ``"warp"``
is MuJoCo Warp as MJX 3.17 bundles it (``mjx.put_model(m, impl="warp")``, needs warp-lang):
the same ``mjx.step``/``mjx.kinematics``/``mjx.forward`` calls, the same ``mjx.Data`` public
fields (``qpos``, ``xpos``, ``xmat``, ``geom_xpos``, ``site_xpos``, ``sensordata``, ...), so
costs, feasibility and the closed-form obstacle distances are computed from the same arrays.

What differs is the data. Warp keeps one pool of contacts for every world of a batch
(``naconmax`` for all of them) and ``njmax`` constraint rows per world, so a data template
is made for a batch size (``make_data(..., worlds=N)``): MuJoCo Warp's own per-world default
times N contacts (none where no geom pair can collide), its default ``njmax``. When a batch
needs more, Warp drops the excess and sets a per-world ``overflow`` bit, which the rollout
turns into an infeasible sample (``capacity_overflow``), never a silently wrong one.
"""

from __future__ import annotations

import contextlib
import os
import sys

import mujoco

from mjx_mppi._errors import HyperparameterError, TaskError
from mjx_mppi._mjx import import_mjx

BACKENDS = ("jax", "warp")
# warp.JaxCallableGraphMode by lower-case name; None leaves MJX's default (JAX on a CPU, WARP on a
# GPU).
GRAPH_MODES = ("none", "jax", "warp", "warp_staged", "warp_staged_ex")
WARP_PIN = "warp-lang==1.18.0"  # what mujoco-mjx 3.17.0 pins (pyproject's `warp` extra)
# MuJoCo Warp's OverflowType bits for buffers too small (contacts, constraint rows, CCD, ...);
# ITERATIONS (1 << 9) and LS_ITERATIONS (1 << 10) only say the solver's iteration limit was
# reached, which MJX's JAX solver also does silently, so they are not counted.
CAPACITY_OVERFLOW_BITS = (1 << 9) - 1 | (1 << 11)


def require_warp() -> None:
    """``HyperparameterError`` unless MJX can use Warp (warp-lang importable)."""
    import_mjx()
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        raise HyperparameterError(
            f"backend 'warp' needs warp-lang, which is not installed: pip install '{WARP_PIN}' "
            "(or the mjx-mppi[warp] extra), or use backend='jax'"
        )


class PreallocationWarning(UserWarning):
    """MJX-Warp on a GPU while JAX preallocates most of the card's memory (its default)."""


def check_preallocation() -> None:
    """A ``PreallocationWarning`` when MJX-Warp will run on a GPU under JAX's default
    preallocation (75 % of the card taken at start): Warp's CUDA graph creation then runs out of
    memory (measured: the push scene at N = 16384 on one H100). The fix, before JAX starts:
    ``XLA_PYTHON_CLIENT_PREALLOCATE=false`` (the command line sets it itself)."""
    import warnings

    import jax

    if jax.devices()[0].platform not in ("gpu", "cuda"):
        return
    if os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", "").lower() in ("false", "0"):
        return
    if (
        "XLA_PYTHON_CLIENT_MEM_FRACTION" in os.environ
        or "XLA_PYTHON_CLIENT_ALLOCATOR" in os.environ
    ):
        return  # the user sized JAX's pool: theirs to judge
    warnings.warn(
        "MJX-Warp runs on this GPU while JAX preallocates 75% of its memory, which can leave "
        "Warp's CUDA graphs out of memory (measured at N = 16384); set "
        "XLA_PYTHON_CLIENT_PREALLOCATE=false in the environment before JAX starts (before the "
        "first jax call), as the mjx-mppi command does",
        PreallocationWarning,
        stacklevel=4,
    )


def quiet_warp() -> None:
    """Silence Warp's start-up banner and its line per kernel module loaded (on stdout), for
    programs whose stdout is their result (the command line, the benchmarks). No-op without Warp."""
    import_mjx()
    from mujoco.mjx import warp as mjx_warp

    if mjx_warp.WARP_INSTALLED:
        mjx_warp.warp.config.log_level = mjx_warp.warp.LOG_WARNING


def warp_accepts(mj_model: mujoco.MjModel) -> bool:
    """Whether MuJoCo Warp can step ``mj_model`` (its ``put_model`` raises nothing); False
    without warp-lang or with ``jax_enable_x64`` on (Warp steps in float32 only). Warp's banner
    and native notices stay off meanwhile. For the JAX backend's refusal to point at the
    backend that would take the model: a probe, so any error of Warp's only means no."""
    import jax

    mjx = import_mjx()
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED or jax.config.jax_enable_x64:
        return False
    config = mjx_warp.warp.config
    level = config.log_level
    config.log_level = mjx_warp.warp.LOG_WARNING
    try:
        with _native_stderr_silenced():
            mjx.put_model(mj_model, impl="warp")
    # NotImplementedError for a feature, or anything else Warp raises: no.
    except Exception:
        return False
    finally:
        config.log_level = level
    return True


@contextlib.contextmanager
def _native_stderr_silenced():
    """File descriptor 2 on /dev/null meanwhile: what native code writes there (Warp's start
    prints "Could not find or load the NVIDIA CUDA driver" on a machine without a GPU), which
    would otherwise come before an error's one line."""
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def put_warp_model(mj_model: mujoco.MjModel, graph_mode: str | None = None, where: str = "model"):
    """The Warp ``mjx.Model`` of ``mj_model`` in ``graph_mode`` (a name of
    ``GRAPH_MODES``; None: MJX's default). One-line errors naming the JAX backend: a
    ``HyperparameterError`` for a missing warp-lang or float64 JAX, a ``TaskError`` (prefixed
    with ``where``) for a model feature MuJoCo Warp lacks."""
    import jax

    mjx = import_mjx()

    require_warp()
    from mujoco.mjx import warp as mjx_warp

    if jax.config.jax_enable_x64:
        raise HyperparameterError(
            "backend 'warp' steps in float32 and jax_enable_x64 is on; turn it off "
            "or use backend='jax'"
        )
    mode = None if graph_mode is None else getattr(mjx_warp.types.GraphMode, graph_mode.upper())
    try:
        return mjx.put_model(mj_model, impl="warp", graph_mode=mode)
    except NotImplementedError as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise TaskError(
            f"{where}: MJX backend 'warp' cannot step this model ({reason}); try backend='jax'"
        ) from None


def make_data(mj_model: mujoco.MjModel, model, backend: str = "jax", worlds: int = 1):
    """A zeroed ``mjx.Data`` template for ``model`` (``Task.mjx_model_for``), sized for a batch of
    ``worlds`` rollouts vmapped together (Warp's contact pool; ignored by JAX)."""
    mjx = import_mjx()

    if backend == "jax":
        return mjx.make_data(model)
    from mujoco.mjx.third_party.mujoco_warp._src import io as warp_io

    # MuJoCo Warp's own per-world defaults (what its make_data picks for one world).
    # No room where no geom pair passes MuJoCo Warp's collision filter (e.g. the Dubins scene).
    per_world = warp_io._default_nconmax(mj_model) if len(model._impl.nxn_geom_pair_filtered) else 0
    return mjx.make_data(
        mj_model, impl="warp", naconmax=per_world * worlds, njmax=warp_io._default_njmax(mj_model)
    )


def capacity_overflow(data):
    """True where Warp dropped contacts or constraint rows for lack of room (any step since
    the template: the bits are sticky); a traced bool, False for the JAX backend."""
    import jax.numpy as jnp

    overflow = getattr(data._impl, "overflow", None)
    if overflow is None:
        return jnp.asarray(False)
    return (overflow & CAPACITY_OVERFLOW_BITS) != 0
