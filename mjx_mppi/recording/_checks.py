"""Shape checks of what a `Recorder` is given, on the host, before anything is logged.

``ValueError`` naming the field, its shape and the one expected; no rerun here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    # IterationInfo carries both the diagnostics and the trace fields.
    from mjx_mppi.core._types import IterationInfo as Diagnostics
    from mjx_mppi.core._types import IterationInfo as Trace


def check_arguments(path, connect, every, max_logged_samples, histogram_bins) -> None:
    """``ValueError`` naming the argument for a `Recorder` that could not record."""
    if path is None and connect is None:
        raise ValueError(
            "Recorder needs a path to write, a viewer to connect to, or both; got neither."
        )
    for name, value in (
        ("every", every),
        ("max_logged_samples", max_logged_samples),
        ("histogram_bins", histogram_bins),
    ):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}.")


def check_types(diagnostics, trace) -> None:
    """``TypeError`` unless both are the planner's ``IterationInfo`` (``PlanResult.diagnostics``,
    a chunk of ``Planner.run_chunks``, ``StepInfo.diagnostics``; trace may be None)."""
    from mjx_mppi.core._types import IterationInfo

    for name, value in (("diagnostics", diagnostics), ("trace", trace)):
        if value is not None and not isinstance(value, IterationInfo):
            raise TypeError(
                f"Recorder.log_iterations takes the planner's IterationInfo as {name} "
                f"(PlanResult.diagnostics or a chunk of Planner.run_chunks), got "
                f"{type(value).__name__}; build a synthetic one with "
                "mjx_mppi.core.iteration_info(...)"
            )


def check_diagnostics(diagnostics: Diagnostics, scalar_fields: Sequence[str]) -> int:
    """Validates field shapes (``scalar_fields`` (K,), ``mean`` (K, T, nu)) and returns K."""
    free_energy_shape = np.shape(diagnostics.free_energy)
    if len(free_energy_shape) != 1:
        raise ValueError(f"diagnostics.free_energy has shape {free_energy_shape}, expected (K,).")
    (num_iterations,) = free_energy_shape
    for name in scalar_fields:
        shape = np.shape(getattr(diagnostics, name))
        if shape != (num_iterations,):
            raise ValueError(
                f"diagnostics.{name} has shape {shape}, expected (K,) = ({num_iterations},) "
                "like diagnostics.free_energy."
            )
    mean_shape = np.shape(diagnostics.mean)
    if len(mean_shape) != 3 or mean_shape[0] != num_iterations:
        raise ValueError(
            f"diagnostics.mean has shape {mean_shape}, expected (K, T, nu) "
            f"with K = {num_iterations}."
        )
    return num_iterations


def check_trace(
    trace: Trace, num_iterations: int, max_logged_samples: int, num_traced: int
) -> bool:
    """``ValueError`` unless ``sample_positions`` is (K, M, T+1, 3) with M <=
    ``max_logged_samples``,
    ``sample_weights`` and ``sample_feasible`` (K, M), ``mean_positions`` (K, T+1, 3), ``weights``
    (K, N), and, where the trace has them, ``sample_traced`` (K, M, T+1, P, 3) and
    ``mean_traced`` (K, T+1, P, 3) with P = ``num_traced``. Returns whether it has them."""
    positions_shape = np.shape(trace.sample_positions)
    if len(positions_shape) != 4 or positions_shape[0] != num_iterations or positions_shape[3] != 3:
        raise ValueError(
            f"trace.sample_positions has shape {positions_shape}, expected (K, M, T+1, 3) "
            f"with K = {num_iterations}."
        )
    num_logged, num_states = positions_shape[1], positions_shape[2]
    if num_logged > max_logged_samples:
        raise ValueError(
            f"trace holds {num_logged} trajectories per iteration, more than "
            f"max_logged_samples={max_logged_samples}; select fewer on device or raise "
            "Recorder(max_logged_samples=...)."
        )
    expected = {
        "sample_weights": (num_iterations, num_logged),
        "sample_feasible": (num_iterations, num_logged),
        "mean_positions": (num_iterations, num_states, 3),
    }
    has_traced = num_traced > 0 and getattr(trace, "sample_traced", None) is not None
    if has_traced:
        expected["sample_traced"] = (num_iterations, num_logged, num_states, num_traced, 3)
        expected["mean_traced"] = (num_iterations, num_states, num_traced, 3)
    for name, shape in expected.items():
        if np.shape(getattr(trace, name)) != shape:
            raise ValueError(
                f"trace.{name} has shape {np.shape(getattr(trace, name))}, expected {shape} "
                "to match trace.sample_positions and the task's traced sites and bodies."
            )
    weights_shape = np.shape(trace.weights)
    if len(weights_shape) != 2 or weights_shape[0] != num_iterations:
        raise ValueError(
            f"trace.weights has shape {weights_shape}, expected (K, N) with K = {num_iterations}."
        )
    return has_traced


def check_metrics(metrics: Sequence[str], declared: Sequence[str]) -> None:
    """``ValueError`` naming the MPC metrics not declared in ``Recorder(mpc_metrics=...)``."""
    undeclared = sorted(set(metrics) - set(declared))
    if undeclared:
        raise ValueError(
            f"metrics has keys {undeclared} not among mpc_metrics={list(declared)}; "
            "declare every per-step metric in Recorder(..., mpc_metrics=...)."
        )


def as_path(positions: np.ndarray, name: str, expected: str) -> np.ndarray:
    """``positions`` as a float32 (n, 3) array; ``ValueError`` naming ``expected`` otherwise."""
    positions = np.asarray(positions, dtype=np.float32)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"{name} has shape {positions.shape}, expected {expected}.")
    return positions


def as_states(qpos: np.ndarray, nq: int, name: str, ndim: int) -> np.ndarray:
    """``qpos`` as a finite float64 array, (nq,) for ``ndim`` 1 or (S, nq) for 2."""
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != ndim or qpos.shape[-1] != nq or not np.isfinite(qpos).all():
        expected = "(nq,)" if ndim == 1 else "(S, nq)"
        raise ValueError(
            f"{name} has shape {qpos.shape}, expected a finite {expected} array with nq = {nq}."
        )
    return qpos
