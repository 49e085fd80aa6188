"""Rerun recordings of planner runs, written on the host as the run goes.

A `Recorder` streams to an ``.rrd`` file: the MJCF scene once (static), then whatever the
planner returns after each ``plan`` call or MPC step, flushed to the file before the call
returns, so a run killed midway leaves a readable file holding every flushed iteration (such
a file has no RRD footer; ``rerun rrd verify --check-footers false`` accepts it). Nothing
here runs inside jitted code, and no other module of the package imports this one (or
``record_scene``) at import time (the CLI imports it only to record), so ``import mjx_mppi``
does not import rerun.

Timelines: ``iteration`` is a global planner-iteration counter that successive calls continue
(chunks of one long plan, or successive MPC steps); ``mpc_step`` counts receding-horizon steps.
Iterations logged within an MPC step carry both, so scrubbing either timeline works. Rerun's
automatic ``log_time`` and ``log_tick`` timelines are disabled: wall-clock time belongs in the
metrics (e.g. solve time), and without them the viewer has only these two to choose from.

The entity paths and what each holds are tabled in ``mjx_mppi.record_scene``, which draws the
scene, the sampled and planned paths and the weight charts; `Recorder` logs the rest.

The default blueprint, sent when the recording starts, opens on a 3D view of ``scene``,
``plan`` and the MPC paths, one time-series plot per diagnostic (and per declared MPC
metric), and tabs with the weight histogram, the sorted weights, the mean controls and the
events; the time panel starts on ``mpc_step`` when MPC metrics are declared, else on
``iteration``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from mjx_mppi import record_scene

if TYPE_CHECKING:
    # IterationInfo carries both the diagnostics and the trace fields.
    from mjx_mppi.datatypes import IterationInfo as Diagnostics
    from mjx_mppi.datatypes import IterationInfo as Trace

SCALAR_FIELDS = (
    "free_energy",
    "mean_cost",
    "best_sample_cost",
    "grad_norm",
    "ess",
    "acceptance",
    "step_size",
    "status",
)
"""The `Diagnostics` fields logged as ``diagnostics/<field>`` scalars, in plot order."""

_STATUS_MESSAGES = {
    1: "no feasible sample; update skipped",
    2: "non-finite value in this iteration",
}

class RecordingSummary(NamedTuple):
    """What a recording holds, as read back by `read_summary`."""

    entity_paths: frozenset[str]
    """Every entity path with data, without the leading ``/`` (Rerun's ``__properties`` too)."""
    iterations: tuple[int, ...]
    """Sorted distinct values on the ``iteration`` timeline."""
    mpc_steps: tuple[int, ...]
    """Sorted distinct values on the ``mpc_step`` timeline."""
    num_blueprints: int
    """Number of blueprint stores in the file (1 for a `Recorder` file)."""


class Recorder:
    """Streams a planner run to an ``.rrd`` file; use as a context manager or call `close`.

    Args:
      path: the ``.rrd`` file to write (overwritten).
      model: the MJCF scene, drawn once as static geometry.
      data: the start state; its ``qpos`` and mocap poses place the bodies, after a
        ``mj_forward`` on a copy. ``None`` draws the model at ``qpos0``.
      max_logged_samples: the most sampled trajectories accepted per iteration (the planner
        selects them on device); a `Trace` with more is rejected, which bounds the file size.
      histogram_bins: number of equal-width bins of ``weights/histogram`` (in log10(N wbar)).
      mpc_metrics: names of the per-step metrics that `log_mpc_step` will receive; each gets
        a plot in the default blueprint, and the time panel starts on ``mpc_step``. Leave
        empty for trajectory optimisation.
      application_id: Rerun application id; the viewer keeps one layout per id.
    """

    def __init__(
        self,
        path: str | Path,
        model: mujoco.MjModel,
        data: mujoco.MjData | None = None,
        *,
        max_logged_samples: int = 64,
        histogram_bins: int = 32,
        mpc_metrics: Sequence[str] = (),
        application_id: str = "mjx_mppi",
    ) -> None:
        """Opens ``path``, sends the blueprint and draws the scene (arguments: see the class)."""
        if max_logged_samples < 1:
            raise ValueError(
                f"max_logged_samples must be a positive integer, got {max_logged_samples!r}; "
                "pass the number of trajectories the planner selects per iteration."
            )
        if histogram_bins < 1:
            raise ValueError(
                f"histogram_bins must be a positive integer, got {histogram_bins!r}."
            )
        self.max_logged_samples = max_logged_samples
        self.histogram_bins = histogram_bins
        self.mpc_metrics = tuple(mpc_metrics)
        self._next_iteration = 0
        self._closed = False

        self._stream = rr.RecordingStream(application_id)
        self._stream.save(path)
        self._stream.set_log_tick_enabled(False)
        self._stream.set_log_time_enabled(False)
        # make_active: a layout the user changed for this application id must not hide the
        # views this recording is meant to be read with.
        self._stream.send_blueprint(_default_blueprint(self.mpc_metrics), make_active=True)
        self._stream.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        record_scene.log_scene(self._stream, model, data)
        self._stream.flush()

    @property
    def next_iteration(self) -> int:
        """The ``iteration`` value the next logged planner iteration will get."""
        return self._next_iteration

    def log_iterations(
        self,
        diagnostics: Diagnostics,
        trace: Trace | None = None,
        *,
        mpc_step: int | None = None,
    ) -> range:
        """Logs the K iterations of one planner call and flushes them to the file.

        Args:
          diagnostics: per-iteration planner output; fields of shape (K,), ``mean`` (K, T, nu).
          trace: optional per-iteration samples: ``sample_positions`` (K, M, T+1, 3),
            ``sample_weights`` and ``sample_feasible`` (K, M), ``weights`` (K, N),
            ``mean_positions`` (K, T+1, 3), with M <= ``max_logged_samples``.
          mpc_step: the MPC step these iterations belong to, stamped on every entry.

        Returns:
          The ``iteration`` values given to these K iterations.
        """
        self._check_open()
        num_iterations = _check_diagnostics(diagnostics)
        if trace is not None:
            _check_trace(trace, num_iterations, self.max_logged_samples)
        iterations = range(self._next_iteration, self._next_iteration + num_iterations)
        self._next_iteration += num_iterations

        _send_scalars(self._stream, diagnostics, iterations, mpc_step)
        mean = np.asarray(diagnostics.mean)
        status = np.asarray(diagnostics.status)
        for k, iteration in enumerate(iterations):
            self._set_time(iteration=iteration, mpc_step=mpc_step)
            for j in range(mean.shape[2]):
                self._stream.log(["plan", "controls", str(j)], rr.BarChart(mean[k, :, j]))
            if status[k] != 0:
                message = _STATUS_MESSAGES.get(int(status[k]), f"status {int(status[k])}")
                event = rr.TextLog(message, level=rr.TextLogLevel.WARN)
                self._stream.log("diagnostics/events", event)
            if trace is not None:
                record_scene.log_samples(self._stream, trace, k, self.histogram_bins)
        self._stream.flush()
        return iterations

    def log_mpc_step(
        self,
        step: int,
        executed_positions: np.ndarray,
        plan_positions: np.ndarray,
        metrics: Mapping[str, float],
    ) -> None:
        """Logs one receding-horizon step on the ``mpc_step`` timeline and flushes it.

        Args:
          step: the MPC step index.
          executed_positions: (S, 3) world positions of the task's body executed so far.
          plan_positions: (T+1, 3) the body path of the plan chosen at this step.
          metrics: per-step scalars; keys must be among ``mpc_metrics`` given at
            construction. Non-finite values are not logged.
        """
        self._check_open()
        executed_positions = _as_path(executed_positions, "executed_positions", "(S, 3)")
        plan_positions = _as_path(plan_positions, "plan_positions", "(T+1, 3)")
        undeclared = sorted(set(metrics) - set(self.mpc_metrics))
        if undeclared:
            raise ValueError(
                f"metrics has keys {undeclared} not among mpc_metrics={list(self.mpc_metrics)}; "
                "declare every per-step metric in Recorder(..., mpc_metrics=...)."
            )
        self._set_time(mpc_step=step)
        record_scene.log_mpc_paths(self._stream, executed_positions, plan_positions)
        for name, value in metrics.items():
            if np.isfinite(value):
                self._stream.log(["mpc", "metrics", name], rr.Scalars(float(value)))
        self._stream.flush()

    def close(self) -> None:
        """Flushes everything and finalises the file (writes the RRD footer). Idempotent."""
        if self._closed:
            return
        self._stream.flush()
        self._stream.disconnect()
        self._closed = True

    def __enter__(self) -> Recorder:
        """Returns this recorder; leaving the ``with`` block calls `close`."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Closes the recording, whether or not the block raised."""
        self.close()

    def _check_open(self) -> None:
        """``RuntimeError`` once `close` has run."""
        if self._closed:
            raise RuntimeError("this Recorder is closed; create a new one to record again.")

    def _set_time(self, *, iteration: int | None = None, mpc_step: int | None = None) -> None:
        """Sets the timelines of the next entries: exactly the ones given."""
        # Rerun's time is sticky per thread: clear it so an iteration logged outside MPC does
        # not inherit the mpc_step of an earlier call, and vice versa.
        self._stream.reset_time()
        if iteration is not None:
            self._stream.set_time("iteration", sequence=iteration)
        if mpc_step is not None:
            self._stream.set_time("mpc_step", sequence=mpc_step)


def read_summary(path: str | Path) -> RecordingSummary:
    """Reads back which entities and timeline values a recording holds.

    Reads a file without footer (its writer was killed) by scanning it whole. A kill in the
    middle of a write also leaves a partial last message, which Rerun's Python reader rejects;
    ``rerun rrd merge --continue-on-error KILLED.rrd -o REPAIRED.rrd`` copies every whole one.
    """
    reader = RrdReader(path)
    try:
        chunks = reader.stream()
    except RuntimeError as error:
        raise RuntimeError(
            f"{error}. If the writer was killed mid-write, repair the file with "
            f"`rerun rrd merge --continue-on-error {path} -o REPAIRED.rrd` and read that."
        ) from error
    entity_paths: set[str] = set()
    timeline_values: dict[str, set[int]] = {"iteration": set(), "mpc_step": set()}
    for chunk in chunks:
        entity_paths.add(chunk.entity_path.lstrip("/"))
        batch = chunk.to_record_batch()
        for timeline, values in timeline_values.items():
            if timeline in chunk.timeline_names:
                values.update(batch.column(timeline).to_pylist())
    return RecordingSummary(
        entity_paths=frozenset(entity_paths),
        iterations=tuple(sorted(timeline_values["iteration"])),
        mpc_steps=tuple(sorted(timeline_values["mpc_step"])),
        num_blueprints=len(reader.blueprints()),
    )


def _check_diagnostics(diagnostics: Diagnostics) -> int:
    """Validates field shapes (``SCALAR_FIELDS`` (K,), ``mean`` (K, T, nu)) and returns K."""
    free_energy_shape = np.shape(diagnostics.free_energy)
    if len(free_energy_shape) != 1:
        raise ValueError(f"diagnostics.free_energy has shape {free_energy_shape}, expected (K,).")
    (num_iterations,) = free_energy_shape
    for name in SCALAR_FIELDS:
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


def _check_trace(trace: Trace, num_iterations: int, max_logged_samples: int) -> None:
    """``ValueError`` unless ``sample_positions`` is (K, M, T+1, 3) with M <= ``max_logged_samples``,
    ``sample_weights`` and ``sample_feasible`` (K, M), ``mean_positions`` (K, T+1, 3), ``weights`` (K, N)."""
    positions_shape = np.shape(trace.sample_positions)
    if len(positions_shape) != 4 or positions_shape[0] != num_iterations or positions_shape[3] != 3:
        raise ValueError(
            f"trace.sample_positions has shape {positions_shape}, expected (K, M, T+1, 3) "
            f"with K = {num_iterations}."
        )
    num_logged = positions_shape[1]
    if num_logged > max_logged_samples:
        raise ValueError(
            f"trace holds {num_logged} trajectories per iteration, more than "
            f"max_logged_samples={max_logged_samples}; select fewer on device or raise "
            "Recorder(max_logged_samples=...)."
        )
    expected = {
        "sample_weights": (num_iterations, num_logged),
        "sample_feasible": (num_iterations, num_logged),
        "mean_positions": (num_iterations, positions_shape[2], 3),
    }
    for name, shape in expected.items():
        if np.shape(getattr(trace, name)) != shape:
            raise ValueError(
                f"trace.{name} has shape {np.shape(getattr(trace, name))}, expected {shape} "
                "to match trace.sample_positions."
            )
    weights_shape = np.shape(trace.weights)
    if len(weights_shape) != 2 or weights_shape[0] != num_iterations:
        raise ValueError(
            f"trace.weights has shape {weights_shape}, expected (K, N) with K = {num_iterations}."
        )


def _as_path(positions: np.ndarray, name: str, expected: str) -> np.ndarray:
    """``positions`` as a float32 (n, 3) array; ``ValueError`` naming ``expected`` otherwise."""
    positions = np.asarray(positions, dtype=np.float32)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"{name} has shape {positions.shape}, expected {expected}.")
    return positions


def _send_scalars(
    stream: rr.RecordingStream,
    diagnostics: Diagnostics,
    iterations: range,
    mpc_step: int | None,
) -> None:
    """Logs ``diagnostics/<field>`` for all K iterations, (K,) each: one column per field, one
    call each instead of K; non-finite values are skipped."""
    iteration_index = np.asarray(iterations, dtype=np.int64)
    for name in SCALAR_FIELDS:
        values = np.asarray(getattr(diagnostics, name), dtype=np.float64)
        finite = np.isfinite(values)
        if not finite.any():
            continue
        indexes = [rr.TimeColumn("iteration", sequence=iteration_index[finite])]
        if mpc_step is not None:
            indexes.append(rr.TimeColumn("mpc_step", sequence=np.full(finite.sum(), mpc_step)))
        columns = rr.Scalars.columns(scalars=values[finite])
        stream.send_columns(f"diagnostics/{name}", indexes=indexes, columns=columns)


def _default_blueprint(mpc_metrics: tuple[str, ...]) -> rrb.Blueprint:
    """3D scene beside the diagnostic plots, weights and events in tabs below the plots."""
    scene = rrb.Spatial3DView(
        name="scene",
        origin="/",
        contents=["scene/**", "plan/samples/**", "plan/mean", "mpc/executed", "mpc/plan"],
    )
    # One plot per quantity (their scales differ by orders of magnitude); the view title names
    # it, so the legend would only hide the curve.
    no_legend = rrb.PlotLegend(visible=False)
    plots = [
        rrb.TimeSeriesView(name=name, origin=f"diagnostics/{name}", plot_legend=no_legend)
        for name in SCALAR_FIELDS
    ]
    plots += [
        rrb.TimeSeriesView(name=f"mpc {name}", origin=f"mpc/metrics/{name}", plot_legend=no_legend)
        for name in mpc_metrics
    ]
    details = rrb.Tabs(
        rrb.BarChartView(
            name="weight histogram, log10(N w)", origin="weights/histogram", plot_legend=no_legend
        ),
        rrb.BarChartView(name="sorted weights", origin="weights/sorted", plot_legend=no_legend),
        rrb.BarChartView(name="mean controls", origin="plan/controls"),
        rrb.TextLogView(name="events", origin="diagnostics/events"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            scene,
            rrb.Vertical(rrb.Grid(*plots, grid_columns=2), details, row_shares=[3, 2]),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="mpc_step" if mpc_metrics else "iteration"),
    )
