"""Rerun recordings of planner runs, written on the host as the run goes.

A `Recorder` streams to an ``.rrd`` file, a running Rerun viewer (``connect``), or both: the
scene once, then what the planner returns after each ``plan`` call or MPC step. What is logged
is flushed every ``flush_interval`` seconds (one chunk per entity: a file sink keeps metadata
per chunk in memory until it writes the footer, so flushing every call made the process grow
with the recording) and by `flush` and `close`; a run killed midway leaves a readable file of
every flushed iteration (without RRD footer: ``rerun rrd verify --check-footers false``
accepts it). The file is written through ``mjx_mppi.recording._file``: a full disk raises
`RecordingWriteError` from the next flush instead of hanging, and the file stays readable.
Nothing here runs in jitted code, and only the CLI imports the ``record*`` modules (when it
records), so ``import mjx_mppi`` does not import rerun.

Timelines: ``iteration`` is a global planner-iteration counter that successive calls continue
(chunks of one long plan, or successive MPC steps); ``mpc_step`` counts receding-horizon steps;
``plan_step`` is the state index 0..T along the plan a ``plan`` run chose (`log_plan`).
Iterations of an MPC step carry both ``iteration`` and ``mpc_step``. Rerun's automatic
``log_time`` and ``log_tick`` timelines are disabled.

Entity paths (``<body>``, ``<geom>``, ``<site>``: MJCF names; ``<kind>/<name>``: a traced site
or body, ``site/fingertip``; ``<field>``: a `Diagnostics` field):

=================================== ============ ======================== ========================
entity path                         archetype    timelines                content
=================================== ============ ======================== ========================
``scene/<body>``                    Transform3D  static, or iteration     the body's world pose: at
                                                 [mpc_step], mpc_step,    the start (iteration 0),
                                                 plan_step                after each MPC step, along
                                                                          the chosen plan
``scene/<body>/<geom>``             shape        static                   visible geoms in the
                                                                          body's frame, ``role``
``scene/<body>/sites/<site>``       Points3D     static                   a traced site's marker
``goal/<kind>/<name>``,             Points3D     as ``scene/<body>``      each cost term's target,
``goal/qpos_target``                                                      the qpos cost's goal
``plan/samples/feasible``,          LineStrips3D iteration [mpc_step]     logged samples' body
``.../infeasible``, ``plan/mean``                                         paths (viridis by weight,
                                                                          ``weight``), the mean's
``plan/<kind>/<name>/feasible``,    LineStrips3D iteration [mpc_step]     the same for each traced
``.../infeasible``, ``.../mean``                                          site and body
``plan/chosen[/<kind>/<name>]``     LineStrips3D plan_step                the chosen plan's paths
``plan/controls/<j>``               BarChart     iteration [mpc_step]     the mean's controls (T,)
``weights/histogram``,              BarChart     iteration [mpc_step]     log10(N wbar) counts (sum
``weights/sorted``                                                        N); all N weights sorted
``diagnostics/<field>``             Scalars      iteration [mpc_step]     free_energy, ..., status
``diagnostics/events``              TextLog      iteration [mpc_step]     a status that is not ok
``mpc/executed[/<kind>/<name>]/``   LineStrips3D mpc_step                 executed path so far, in
``part/<k>``, ``mpc/plan[/<kind>/``                                       parts of 256 states (the
``<name>]``                                                               step's part only); the
                                                                          chosen plan's path
``mpc/metrics/<name>``              Scalars      mpc_step                 per-step metrics
=================================== ============ ======================== ========================

Geoms left at MuJoCo's default grey are coloured by role (robot, object, obstacle, world,
target: ``mjx_mppi.recording._state``). ``every`` thins what is logged: the per-iteration paths,
weights and controls of every N-th iteration and the paths and poses of every N-th MPC step;
the scalars (diagnostics, MPC metrics) and events of all.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from datetime import timedelta
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import rerun as rr

from mjx_mppi.recording import _checks as checks
from mjx_mppi.recording import _samples as record_samples
from mjx_mppi.recording import _scene as record_scene
from mjx_mppi.recording._blueprint import SCALAR_FIELDS, default_blueprint
from mjx_mppi.recording._columns import ColumnBuffer
from mjx_mppi.recording._file import FileRelay, RecordingWriteError
from mjx_mppi.recording._state import SceneKinematics, geom_roles, goal_names, traced_names

if TYPE_CHECKING:
    from mjx_mppi.core._types import IterationInfo as Diagnostics
    from mjx_mppi.core._types import IterationInfo as Trace
    from mjx_mppi.tasks._task import Task

DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
"""Where ``rerun`` (the viewer, started with no arguments) listens for a live stream."""


class Recorder:
    """Streams a planner run to an ``.rrd`` file and/or a live viewer; a context manager.

    Args:
      path: the ``.rrd`` file to write (overwritten), or ``None`` with ``connect``.
      model: the MJCF scene, drawn once (``task.mj_model`` when ``task`` is given).
      data: the start state; its ``qpos`` and mocap poses place the bodies. ``None``: ``qpos0``.
      task: the task planned (optional): its traced sites and bodies get sample paths and
        markers, its cost terms' targets goal points, its obstacles their colour.
      every: log the paths, weights, controls and poses of every ``every``-th iteration and
        MPC step only (module docstring); 1 logs all.
      connect: a viewer's URL (``rerun+http://HOST:PORT/proxy``) to stream to as well.
      max_logged_samples: the most sampled trajectories accepted per iteration (the planner
        selects them on device); a `Trace` with more is rejected, which bounds the file size.
      histogram_bins: number of equal-width bins of ``weights/histogram`` (in log10(N wbar)).
      mpc_metrics: names of the per-step metrics that `log_mpc_step` will receive; each gets
        a plot in the default blueprint, and the time panel starts on ``mpc_step``. Leave
        empty for trajectory optimisation.
      application_id: Rerun application id; the viewer keeps one layout per id.
      flush_interval: the most seconds between flushes (module docstring); default 1 s to a
        file, 0.2 s when streaming to a viewer.

    Raises ``ConnectionError`` when no viewer answers at ``connect``; the logging methods raise
    `RecordingWriteError` once the file could not be written (the disk is full).
    """

    def __init__(
        self,
        path: str | Path | None,
        model: mujoco.MjModel,
        data: mujoco.MjData | None = None,
        *,
        task: Task | None = None,
        every: int = 1,
        connect: str | None = None,
        max_logged_samples: int = 64,
        histogram_bins: int = 32,
        mpc_metrics: Sequence[str] = (),
        application_id: str = "mjx_mppi",
        flush_interval: float | None = None,
    ) -> None:
        """Opens the sinks, sends the blueprint and draws the scene (arguments: see the class)."""
        checks.check_arguments(path, connect, every, max_logged_samples, histogram_bins)
        self.model, self.task, self.every = model, task, int(every)
        self.max_logged_samples = max_logged_samples
        self.histogram_bins = histogram_bins
        self.mpc_metrics = tuple(mpc_metrics)
        self.connect = connect
        self._next_iteration = 0
        self._closed = False
        self._kinematics = SceneKinematics(model, task)
        self._traced, self._goals = traced_names(task), goal_names(task)
        self._histogram_size = None
        self._mpc_step_with_iterations = None
        self._params = dict(task.params) if task is not None else {}
        start = mujoco.MjData(model) if data is None else data
        if model.nmocap:
            self._params.update(
                mocap_pos=start.mocap_pos.copy(), mocap_quat=start.mocap_quat.copy()
            )
        start_pose = self._kinematics.poses(start.qpos, self._params)
        self._executed, self._executed_traced = (
            record_samples.PathParts(),
            record_samples.PathParts(),
        )
        self._executed_traced.extend([start_pose.traced])

        self.flush_interval = (
            (1.0 if connect is None else 0.2) if flush_interval is None else float(flush_interval)
        )
        self._stream, self._relay = _open_stream(application_id, path, connect, self.flush_interval)
        self._columns = ColumnBuffer(self._stream)
        self._write_error_raised = False
        # make_active: a layout the user changed for this application id must not hide the
        # views this recording is meant to be read with.
        self._stream.send_blueprint(default_blueprint(self.mpc_metrics), make_active=True)
        self._stream.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        traced_sites = [name for kind, name in self._traced if kind == "site"]
        record_scene.log_scene(self._stream, model, data, geom_roles(model, task), traced_sites)
        record_samples.log_path_styles(self._stream, self._traced)
        self._send_states([start_pose], [rr.TimeColumn("iteration", sequence=[0])])
        self._columns.send()
        self._last_flush = time.monotonic()
        try:
            self._stream.flush()
        except RuntimeError as error:
            self._stream.disconnect()
            raise ConnectionError(
                f"no Rerun viewer answered at {connect} ({error}); start one first (`rerun`, or "
                "`rerun --port PORT` for rerun+http://127.0.0.1:PORT/proxy)"
            ) from None

    @classmethod
    def for_task(cls, path: str | Path | None, task: Task, **options) -> Recorder:
        """A `Recorder` of ``task``'s scene from its start state (``options``: see the class)."""
        data = mujoco.MjData(task.mj_model)
        data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
        return cls(path, task.mj_model, data, task=task, **options)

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
        wall_time: float | None = None,
    ) -> range:
        """Logs the K iterations of one planner call and flushes them.

        Args:
          diagnostics: per-iteration planner output; fields of shape (K,), ``mean`` (K, T, nu).
          trace: optional per-iteration samples: ``sample_positions`` (K, M, T+1, 3),
            ``sample_weights`` and ``sample_feasible`` (K, M), ``weights`` (K, N),
            ``mean_positions`` (K, T+1, 3), with M <= ``max_logged_samples``, and for a task
            that traces P sites and bodies ``sample_traced`` (K, M, T+1, P, 3) and
            ``mean_traced`` (K, T+1, P, 3) (``IterationInfo``).
          mpc_step: the MPC step these iterations belong to, stamped on every entry.
          wall_time: a real-time run's wall-clock time of the plan (seconds from the episode's
            start), stamped on the ``wall_time`` timeline of every entry.

        Returns:
          The ``iteration`` values given to these K iterations.
        """
        self._check_open()
        checks.check_types(diagnostics, trace)
        num_iterations = checks.check_diagnostics(diagnostics, SCALAR_FIELDS)
        has_traced = trace is not None and checks.check_trace(
            trace, num_iterations, self.max_logged_samples, len(self._traced)
        )
        first = self._next_iteration
        iterations = np.arange(first, first + num_iterations)
        self._next_iteration += num_iterations
        self._mpc_step_with_iterations = mpc_step

        record_samples.send_scalars(
            self._columns, diagnostics, SCALAR_FIELDS, iterations, mpc_step, wall_time
        )
        record_samples.send_events(
            self._columns, np.asarray(diagnostics.status), iterations, mpc_step, wall_time
        )
        rows = np.flatnonzero(iterations % self.every == 0)
        if rows.size:
            indexes = record_samples.index_columns(iterations[rows], mpc_step, wall_time)
            record_samples.send_controls(self._columns, np.asarray(diagnostics.mean)[rows], indexes)
            if trace is not None:
                weights = np.asarray(trace.weights, dtype=np.float64)[rows]
                if weights.shape[1] != self._histogram_size:
                    record_samples.log_histogram_axis(
                        self._columns, weights.shape[1], self.histogram_bins
                    )
                    self._histogram_size = weights.shape[1]
                record_samples.send_weights(self._columns, weights, indexes, self.histogram_bins)
                traced = self._traced if has_traced else ()
                record_samples.send_samples(self._columns, trace, rows, indexes, traced)
        self._flush()
        return range(first, first + num_iterations)

    def log_mpc_step(
        self,
        step: int,
        executed_positions: np.ndarray,
        plan_positions: np.ndarray,
        metrics: Mapping[str, float],
        *,
        qpos: np.ndarray | None = None,
        plan_qpos: np.ndarray | None = None,
        params: Mapping[str, np.ndarray] | None = None,
        wall_time: float | None = None,
    ) -> None:
        """Logs one receding-horizon step on the ``mpc_step`` timeline and flushes it.

        Args:
          step: the MPC step index.
          executed_positions: (S, 3) world positions of the task's body executed so far.
          plan_positions: (T+1, 3) the body path of the plan chosen at this step.
          metrics: per-step scalars; keys must be among ``mpc_metrics`` given at
            construction. Non-finite values are not logged.
          qpos: (nq,) the plant's state after this step's control: every body's pose, the
            goal points and the traced objects' executed paths (give it at every step).
          plan_qpos: (T+1, nq) the chosen plan's states: the traced objects' planned paths.
          params: the run-time parameters at this step (``PlannerState.params``: a moved
            target or mocap body); default the last given, else the task's.
          wall_time: a real-time run's wall-clock time at the end of the step (seconds from
            the episode's start): also on the ``wall_time`` timeline.
        """
        self._check_open()
        executed_positions = checks.as_path(executed_positions, "executed_positions", "(S, 3)")
        plan_positions = checks.as_path(plan_positions, "plan_positions", "(T+1, 3)")
        checks.check_metrics(metrics, self.mpc_metrics)
        nq = self.model.nq
        qpos = None if qpos is None else checks.as_states(qpos, nq, "qpos", 1)
        plan_qpos = None if plan_qpos is None else checks.as_states(plan_qpos, nq, "plan_qpos", 2)
        if params is not None:
            self._params.update({k: np.asarray(v) for k, v in params.items()})
        pose = None if qpos is None else self._kinematics.poses(qpos, self._params)
        if pose is not None:
            self._executed_traced.extend([pose.traced])
        self._executed.extend(executed_positions[self._executed.count :])
        self._set_time(mpc_step=step, wall_time=wall_time)
        for name, value in metrics.items():
            if np.isfinite(value):
                self._stream.log(["mpc", "metrics", name], rr.Scalars(float(value)))
        if step % self.every == 0:
            plan_traced = (
                None if plan_qpos is None else self._kinematics.traced_path(plan_qpos, self._params)
            )
            executed_traced = None if pose is None else self._executed_traced
            record_samples.log_mpc_paths(
                self._stream,
                self._executed,
                plan_positions,
                self._traced,
                executed_traced,
                plan_traced,
            )
            if pose is not None:
                # Also on the iteration timeline, at the first iteration planned from this state.
                indexes = [rr.TimeColumn("mpc_step", sequence=[step])]
                if wall_time is not None:
                    indexes.append(rr.TimeColumn("wall_time", duration=[wall_time]))
                if self._mpc_step_with_iterations == step:
                    indexes.append(rr.TimeColumn("iteration", sequence=[self._next_iteration]))
                self._send_states([pose], indexes)
        self._flush()

    def log_plan(self, qpos: np.ndarray, params: Mapping[str, np.ndarray] | None = None) -> None:
        """Logs the chosen plan's states ``qpos`` (T+1, nq) on the ``plan_step`` timeline: every
        body's pose and the goal points at each state, and the task body's and traced objects'
        paths under ``plan/chosen``; ``params``: the run-time parameters (default the task's)."""
        self._check_open()
        qpos = checks.as_states(qpos, self.model.nq, "qpos", 2)
        params = {**self._params, **{k: np.asarray(v) for k, v in (params or {}).items()}}
        poses = [self._kinematics.poses(q, params) for q in qpos]
        self._send_states(poses, [rr.TimeColumn("plan_step", sequence=np.arange(len(qpos)))])
        self._set_time(plan_step=0)
        paths = (
            {}
            if self.task is None
            else {"plan/chosen": np.stack([p.body_pos[self.task.body_id] for p in poses])}
        )
        for index, (kind, name) in enumerate(self._traced):
            paths[f"plan/chosen/{kind}/{name}"] = np.stack([p.traced[index] for p in poses])
        for entity_path, path in paths.items():
            self._stream.log(entity_path, record_samples.chosen_path(path))
        self._flush()

    def log_properties(self, properties: Mapping[str, object]) -> None:
        """Sends each of ``properties`` (name -> JSON data: the run's resolved configuration, the
        stack's versions, the device) as a recording property, its value one JSON string."""
        import json

        self._check_open()
        for name, value in properties.items():
            self._stream.send_property(name, rr.AnyValues(json=json.dumps(value)))
        self._flush()

    def flush(self) -> None:
        """Sends and flushes everything logged so far: a process killed after this keeps it."""
        self._check_open()
        self._flush(force=True)

    def close(self) -> None:
        """Flushes everything and finalises the file (writes the RRD footer). Idempotent;
        `RecordingWriteError` if the file could not be written (it is closed all the same)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush(force=True, closing=True)
        finally:
            self._stream.disconnect()
            if self._relay is not None:
                self._relay.close()

    def __enter__(self) -> Recorder:
        """Returns this recorder; leaving the ``with`` block calls `close`."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Closes the recording, whether or not the block raised."""
        self.close()

    def _send_states(self, poses, indexes: list) -> None:
        """Every moving body's pose and the goal points of ``poses`` at the rows of ``indexes``."""
        record_scene.send_states(self._columns, self.model, poses, self._goals, indexes)

    def _flush(self, force: bool = False, closing: bool = False) -> None:
        """Sends the held columns and flushes every sink when ``force``d, ``flush_interval`` s
        after the last flush, or with ``_FLUSH_BYTES`` held. A live viewer that went away is
        warned about once, not fatal; a file that could not be written raises (on closing,
        only if not raised before)."""
        now = time.monotonic()
        if (
            not force
            and now - self._last_flush < self.flush_interval
            and self._columns.held_bytes < _FLUSH_BYTES
        ):
            return
        self._last_flush = now
        self._columns.send()
        try:
            self._stream.flush()
        except RuntimeError as error:
            if self.connect is None:
                raise
            warnings.warn(
                f"the Rerun viewer at {self.connect} stopped answering ({error}); "
                "the file (if any) is still written",
                RuntimeWarning,
                stacklevel=3,
            )
        if self._relay is not None:
            self._relay.drain()
            if self._relay.error is not None and not (closing and self._write_error_raised):
                self._write_error_raised = True
                raise RecordingWriteError(
                    f"{self._relay.path}: the recording could not be written "
                    f"({self._relay.error.strerror}) after "
                    f"{self._relay.written} bytes; the file holds what was written before (`rerun "
                    "rrd verify "
                    "--check-footers false` accepts it)"
                )

    def _check_open(self) -> None:
        """``RuntimeError`` once `close` has run."""
        if self._closed:
            raise RuntimeError("this Recorder is closed; create a new one to record again.")

    def _set_time(
        self,
        *,
        mpc_step: int | None = None,
        plan_step: int | None = None,
        wall_time: float | None = None,
    ) -> None:
        """Sets the timelines of the next ``log`` entries: exactly the ones given."""
        # Rerun's time is sticky per thread: clear it so an entry does not inherit the
        # timelines of an earlier call.
        self._stream.reset_time()
        if mpc_step is not None:
            self._stream.set_time("mpc_step", sequence=mpc_step)
        if plan_step is not None:
            self._stream.set_time("plan_step", sequence=plan_step)
        if wall_time is not None:
            self._stream.set_time("wall_time", duration=float(wall_time))


# Held columns above this many bytes are sent without waiting for the flush interval.
_FLUSH_BYTES = 8 * 2**20


def _open_stream(application_id: str, path, connect: str | None, flush_interval: float):
    """(the recording stream, the file's relay or None): the sinks (the file through its
    relay, the live viewer, or both) set, Rerun's batcher ticking every ``flush_interval`` s, and
    its automatic ``log_time`` and ``log_tick`` timelines off."""
    batching = rr.ChunkBatcherConfig(
        flush_tick=timedelta(seconds=flush_interval), flush_num_bytes=_FLUSH_BYTES
    )
    stream = rr.RecordingStream(application_id, batcher_config=batching)
    relay = None if path is None else FileRelay(path)
    sinks = [] if relay is None else [rr.FileSink(relay.sink_path)]
    stream.set_sinks(*sinks, *([] if connect is None else [rr.GrpcSink(connect)]))
    stream.set_log_tick_enabled(False)
    stream.set_log_time_enabled(False)
    return stream, relay
