"""What a `Recorder` draws of the planner's iterations and MPC steps: sampled and planned paths,
weight charts, mean controls, events.

Per-iteration entities are sent in bulk, one ``send_columns`` call per entity for all the
iterations of one planner call (docs/BENCHMARKS.md, "Recording": smaller and faster than one
``log`` per iteration), at the index columns (``rr.TimeColumn``) the caller gives, one row per
logged iteration. Paths: ``plan/samples/feasible`` (coloured by weight) and ``.../infeasible``
for the task's body, ``plan/mean``; the same three under ``plan/<kind>/<name>/`` for every
traced site and body (``Task.trace``: what the cost names, the end effector among them);
``weights/histogram``, ``weights/sorted``, ``plan/controls/<j>``, ``diagnostics/events``,
``diagnostics/<field>``.
MPC steps (``log_mpc_paths``, one row each): ``mpc/executed/part/<k>`` (the executed path, in
parts of ``PART_STATES`` states) and ``mpc/plan`` for the body, ``mpc/executed/<kind>/<name>/
part/<k>`` and ``mpc/plan/<kind>/<name>`` for each traced object.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import rerun as rr

if TYPE_CHECKING:
    from mjx_mppi.core._types import IterationInfo as Trace

# Lower edge of the weight histogram in log10(N wbar): a sample at 1e-4 of the uniform weight
# already contributes nothing visible to the update, and a fixed range keeps the axis still
# while scrubbing iterations.
_LOG_RELATIVE_WEIGHT_FLOOR = -4.0
# Viridis at 0, 0.25, 0.5, 0.75 and 1: weight -> colour without a matplotlib dependency.
_VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64
)
_INFEASIBLE_RGBA = (230, 60, 60, 110)
_MEAN_RGBA = (255, 255, 255, 255)
_EXECUTED_RGBA = (255, 160, 0, 255)
_MPC_PLAN_RGBA = (0, 200, 255, 255)
# In UI points (negative radii in Rerun), so lines read the same at any scene scale.
_SAMPLE_RADIUS = rr.components.Radius.ui_points(1.0)
_PATH_RADIUS = rr.components.Radius.ui_points(3.0)
_STATUS_MESSAGES = {
    1: "no feasible sample; update skipped",
    2: "non-finite value in this iteration",
}


class _ArrowBatch:
    """A ready Arrow array as a component batch: Rerun 0.41's ``BarChart.columns`` cannot
    batch tensors ("Tensors do not support batches"), so the column is built from per-row
    arrays here."""

    def __init__(self, array: pa.Array) -> None:
        """Wraps ``array`` (one element per row)."""
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        """The wrapped array (Rerun's ``ComponentBatchLike`` interface)."""
        return self._array


def _bar_charts(rows: Sequence[np.ndarray]) -> list[rr.ComponentColumn]:
    """A ``BarChart:values`` column, one 1-D tensor per row."""
    arrays = [rr.BarChart(values).values.as_arrow_array() for values in rows]
    return [
        rr.ComponentColumn(rr.BarChart.descriptor_values(), _ArrowBatch(pa.concat_arrays(arrays)))
    ]


def send_controls(stream: rr.RecordingStream, mean: np.ndarray, indexes: list) -> None:
    """``plan/controls/<j>``: the mean's control sequence of actuator j, from ``mean`` (R, T,
    nu)."""
    for j in range(mean.shape[2]):
        stream.send_columns(
            f"plan/controls/{j}", indexes=indexes, columns=_bar_charts(mean[:, :, j])
        )


def index_columns(
    iterations: np.ndarray, mpc_step: int | None, wall_time: float | None = None
) -> list[rr.TimeColumn]:
    """The ``iteration`` column of ``iterations`` (R,) and, for an MPC step, the ``mpc_step``
    column holding it on every row (and the ``wall_time`` one of a real-time run, seconds)."""
    indexes = [rr.TimeColumn("iteration", sequence=iterations)]
    if mpc_step is not None:
        indexes.append(rr.TimeColumn("mpc_step", sequence=np.full(len(iterations), mpc_step)))
    if wall_time is not None:
        indexes.append(rr.TimeColumn("wall_time", duration=np.full(len(iterations), wall_time)))
    return indexes


def send_scalars(
    stream: rr.RecordingStream,
    diagnostics,
    fields: Sequence[str],
    iterations: np.ndarray,
    mpc_step: int | None,
    wall_time: float | None = None,
) -> None:
    """``diagnostics/<field>`` for each of ``fields`` of ``diagnostics`` at ``iterations`` (R,),
    (R,) each: one column per field; non-finite values are skipped."""
    for name in fields:
        values = np.asarray(getattr(diagnostics, name), dtype=np.float64)
        finite = np.isfinite(values)
        if finite.any():
            columns = rr.Scalars.columns(scalars=values[finite])
            stream.send_columns(
                f"diagnostics/{name}",
                indexes=index_columns(iterations[finite], mpc_step, wall_time),
                columns=columns,
            )


def send_events(
    stream: rr.RecordingStream,
    status: np.ndarray,
    iterations: np.ndarray,
    mpc_step: int | None,
    wall_time: float | None = None,
) -> None:
    """``diagnostics/events``: a warning for every iteration whose ``status`` (R,) is not 0."""
    bad = np.flatnonzero(status != 0)
    if bad.size:
        text = [_STATUS_MESSAGES.get(int(s), f"status {int(s)}") for s in status[bad]]
        columns = rr.TextLog.columns(text=text, level=[rr.TextLogLevel.WARN] * bad.size)
        stream.send_columns(
            "diagnostics/events",
            indexes=index_columns(iterations[bad], mpc_step, wall_time),
            columns=columns,
        )


def sample_paths(traced: Sequence[tuple[str, str]]) -> dict[str, str]:
    """Entity path of the samples (``<it>/feasible``, ``<it>/infeasible``) -> that of the mean:
    the body's first, then each traced object's."""
    return {
        "plan/samples": "plan/mean",
        **{f"plan/{kind}/{name}": f"plan/{kind}/{name}/mean" for kind, name in traced},
    }


def log_path_styles(stream: rr.RecordingStream, traced: Sequence[tuple[str, str]]) -> None:
    """The static line widths (and colours, where fixed) of the sample and mean paths: logged
    once instead of with every iteration's strips."""
    for samples, mean in sample_paths(traced).items():
        stream.log(
            f"{samples}/feasible", rr.LineStrips3D.from_fields(radii=[_SAMPLE_RADIUS]), static=True
        )
        infeasible = rr.LineStrips3D.from_fields(radii=[_SAMPLE_RADIUS], colors=[_INFEASIBLE_RGBA])
        stream.log(f"{samples}/infeasible", infeasible, static=True)
        stream.log(
            mean,
            rr.LineStrips3D.from_fields(radii=[_PATH_RADIUS], colors=[_MEAN_RGBA]),
            static=True,
        )


def send_samples(
    stream: rr.RecordingStream,
    trace: Trace,
    rows: np.ndarray,
    indexes: list,
    traced: Sequence[tuple[str, str]],
) -> None:
    """The sample and mean paths of iterations ``rows`` of ``trace``: the body's from
    ``sample_positions`` (K, M, T+1, 3) and ``mean_positions`` (K, T+1, 3), each traced
    object's p from ``sample_traced`` (K, M, T+1, P, 3) and ``mean_traced`` (K, T+1, P, 3),
    coloured by ``sample_weights`` (K, M) where ``sample_feasible`` (K, M)."""
    weights = np.asarray(trace.sample_weights, dtype=np.float64)[rows]
    feasible = np.asarray(trace.sample_feasible, dtype=bool)[rows]
    paths = [(np.asarray(trace.sample_positions)[rows], np.asarray(trace.mean_positions)[rows])]
    for p in range(len(traced)):
        paths.append(
            (
                np.asarray(trace.sample_traced)[rows][:, :, :, p],
                np.asarray(trace.mean_traced)[rows][:, :, p],
            )
        )
    for (samples_path, mean_path), (samples, mean) in zip(sample_paths(traced).items(), paths):
        _send_paths(stream, samples_path, samples.astype(np.float32), weights, feasible, indexes)
        stream.send_columns(
            mean_path,
            indexes=indexes,
            columns=rr.LineStrips3D.columns(strips=mean.astype(np.float32)),
        )


def _send_paths(
    stream, base: str, samples: np.ndarray, weights: np.ndarray, feasible: np.ndarray, indexes
) -> None:
    """``<base>/feasible`` (viridis by weight, ``weight`` their normalised weights) and
    ``<base>/infeasible`` from paths (R, M, T+1, 3), weights and feasibility (R, M)."""
    masked = np.where(feasible, weights, 0.0)
    # Colour relative to the heaviest logged sample of its iteration: weights shrink as 1/N.
    heaviest = masked.max(axis=1, keepdims=True)
    relative = np.divide(masked, heaviest, out=np.zeros_like(masked), where=heaviest > 0)
    columns = rr.ComponentColumnList(
        [
            *rr.LineStrips3D.columns(strips=samples[feasible], colors=_viridis(relative[feasible])),
            *rr.AnyValues.columns(weight=weights[feasible]),
        ]
    )
    stream.send_columns(
        f"{base}/feasible", indexes=indexes, columns=columns.partition(feasible.sum(axis=1))
    )
    columns = rr.LineStrips3D.columns(strips=samples[~feasible]).partition((~feasible).sum(axis=1))
    stream.send_columns(f"{base}/infeasible", indexes=indexes, columns=columns)


def log_histogram_axis(stream: rr.RecordingStream, num_samples: int, histogram_bins: int) -> None:
    """The static abscissa and bar widths of ``weights/histogram`` for N = ``num_samples``:
    ``histogram_bins`` equal bins of log10(N wbar) on [-4, log10 N] (0: the uniform weight)."""
    edges = np.linspace(_LOG_RELATIVE_WEIGHT_FLOOR, np.log10(num_samples), histogram_bins + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    chart = rr.BarChart(centres, abscissa=centres, widths=np.diff(edges))
    axis = [
        chart.abscissa.described(rr.BarChart.descriptor_abscissa()),
        chart.widths.described(rr.BarChart.descriptor_widths()),
    ]
    stream.log("weights/histogram", axis, static=True)


def send_weights(
    stream: rr.RecordingStream, weights: np.ndarray, indexes: list, histogram_bins: int
) -> None:
    """``weights/histogram`` (counts of log10(N wbar), summing to N) and ``weights/sorted``
    (largest first) from all N normalised weights of each row, (R, N)."""
    num_samples = weights.shape[1]
    floor, ceiling = _LOG_RELATIVE_WEIGHT_FLOOR, np.log10(num_samples)
    # Clipping at the floor keeps zero weights (log10 0 = -inf) in the first bin.
    relative = np.log10(np.maximum(weights * num_samples, 10.0**floor))
    edges = np.linspace(floor, ceiling, histogram_bins + 1)
    counts = [np.histogram(row, bins=edges)[0] for row in relative]
    stream.send_columns("weights/histogram", indexes=indexes, columns=_bar_charts(counts))
    stream.send_columns(
        "weights/sorted", indexes=indexes, columns=_bar_charts(-np.sort(-weights, axis=1))
    )


PART_STATES = 256
"""Executed states per part of ``mpc/executed``: each MPC step logs its part only, O(1) data a
step (the whole path at every step made the recording quadratic in the steps, and the
process grow with it)."""


class PathParts:
    """An executed path, logged in parts of ``PART_STATES`` + 1 points: part k holds states
    k B .. (k+1) B (the next part starts at its last point, so the line is unbroken). Keeps the
    points of the parts not yet logged whole."""

    def __init__(self) -> None:
        """An empty path."""
        self.count = 0
        self._first_part = 0  # the first part not yet logged whole
        self._kept: list[np.ndarray] = []  # the points from that part's first state on

    def extend(self, points) -> None:
        """Appends points, each (3,) or (P, 3), copied (a view would keep the caller's whole
        array, the path so far, alive)."""
        self._kept.extend(np.array(p, dtype=np.float32) for p in points)
        self.count += len(points)

    def parts(self) -> list[tuple[int, np.ndarray]]:
        """``(k, points)`` of each part not yet logged whole (points (n, 3) or (n, P, 3)), up
        to the newest point; the parts now logged whole are forgotten."""
        if not self.count:
            return []
        last = max(0, (self.count - 2) // PART_STATES)  # the newest part with a segment
        offset = self._first_part * PART_STATES
        points = np.stack(self._kept)
        out = [
            (k, points[k * PART_STATES - offset : (k + 1) * PART_STATES + 1 - offset])
            for k in range(self._first_part, last + 1)
        ]
        self._kept = self._kept[(last - self._first_part) * PART_STATES :]
        self._first_part = last
        return out


def log_mpc_paths(
    stream: rr.RecordingStream,
    executed: PathParts,
    plan: np.ndarray,
    traced: Sequence[tuple[str, str]] = (),
    executed_traced: PathParts | None = None,
    plan_traced: np.ndarray | None = None,
) -> None:
    """``mpc/executed/part/<k>`` from the parts of the body's executed path (`PathParts` of
    (3,) world positions) and ``mpc/plan`` from (T+1, 3) world positions of the body; for each
    traced object p, ``mpc/executed/<kind>/<name>/part/<k>`` from ``executed_traced`` (points
    (P, 3)) and ``mpc/plan/<kind>/<name>`` from ``plan_traced`` (T+1, P, 3) where given."""
    paths = {"mpc/plan": (plan, _MPC_PLAN_RGBA)}
    paths.update(
        {f"mpc/executed/part/{k}": (points, _EXECUTED_RGBA) for k, points in executed.parts()}
    )
    traced_parts = [] if executed_traced is None else executed_traced.parts()
    for p, (kind, name) in enumerate(traced):
        paths.update(
            {
                f"mpc/executed/{kind}/{name}/part/{k}": (points[:, p], _EXECUTED_RGBA)
                for k, points in traced_parts
            }
        )
        if plan_traced is not None:
            paths[f"mpc/plan/{kind}/{name}"] = (plan_traced[:, p], _MPC_PLAN_RGBA)
    for entity_path, (path, colour) in paths.items():
        strips = rr.LineStrips3D(
            [np.asarray(path, dtype=np.float32)], colors=colour, radii=_PATH_RADIUS
        )
        stream.log(entity_path, strips)


def chosen_path(path: np.ndarray) -> rr.LineStrips3D:
    """The chosen plan's path (T+1, 3), drawn like ``mpc/plan``."""
    return rr.LineStrips3D(
        [np.asarray(path, dtype=np.float32)], colors=_MPC_PLAN_RGBA, radii=_PATH_RADIUS
    )


def _viridis(fraction: np.ndarray) -> np.ndarray:
    """(n,) values in [0, 1] -> (n, 3) uint8 colours."""
    anchors = np.linspace(0.0, 1.0, len(_VIRIDIS))
    fraction = np.clip(fraction, 0.0, 1.0)
    channels = [np.interp(fraction, anchors, _VIRIDIS[:, c]) for c in range(3)]
    return np.stack(channels, axis=-1).round().astype(np.uint8)
