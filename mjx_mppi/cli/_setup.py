"""From a command line to a validated run: the task, the planner, the outputs.

Everything the user passes is checked here, in this order, before any output file is created
or anything compiled: the output paths (``mjx_mppi._outputs``: type, not an input of the run,
ours to replace, not the same file twice), the viewer URL, the task, the hyperparameters,
then a write probe beside each output; the recording's file is created last.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from mjx_mppi._errors import MissingExtraError, has_module
from mjx_mppi._outputs import check_targets, mjcf_files, probe_directory
from mjx_mppi.cli._summary import CliError, check_viewer_url
from mjx_mppi.mpc._config import MpcConfig
from mjx_mppi.sim import _devices as devices
from mjx_mppi.tasks import _backend as backend

MPC_METRICS = ("plan_cost", "acceptance", "solve_time", "clearance", "fallback")
"""The per-step metrics an MPC recording plots."""


def _load_task(args: argparse.Namespace):
    """The task file with ``--horizon``, ``--controls``, ``--control-period`` and ``--backend`` (the
    MJX backend its model is checked for) applied; a line
    about its model (``model_check.ModelWarning``: a cleared flag, a compiler warning) is printed
    as one line on stderr."""
    import warnings

    from mjx_mppi import _validate as validate
    from mjx_mppi.tasks._file import load_task
    from mjx_mppi.tasks._model_check import ModelWarning

    for flag, value in (("--horizon", args.horizon), ("--control-period", args.control_period)):
        if value is not None:
            validate.integer(flag, value, 1, CliError)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ModelWarning)
        task = load_task(
            args.task,
            horizon=args.horizon,
            control_bounds=args.control_bounds,
            control_period=args.control_period,
            backend=args.backend,
        )
    for warning in caught:
        if issubclass(warning.category, ModelWarning):
            print(f"mjx-mppi: warning: {' '.join(str(warning.message).split())}", file=sys.stderr)
        else:
            warnings.warn_explicit(
                warning.message, warning.category, warning.filename, warning.lineno
            )
    return task


def _initial_ctrl(args: argparse.Namespace, task) -> np.ndarray:
    """The first mean (T, nu): ``--initial-ctrl`` held over the horizon, else the task's
    ``ctrl0``."""
    from mjx_mppi import _validate as validate

    if args.initial_ctrl is None:
        return task.ctrl0
    try:
        values = [float(v) for v in args.initial_ctrl.split(",")]
    except ValueError:
        raise CliError(
            f"--initial-ctrl must be {task.nu} comma-separated number{'s' * (task.nu != 1)} (one "
            "per decision actuator), "
            f"got {args.initial_ctrl!r}"
        ) from None
    return validate.control_sequence(
        "--initial-ctrl",
        values,
        task.horizon,
        task.ctrl_lower,
        task.ctrl_upper,
        reject=task.control_bounds == "reject",
        error=CliError,
    )


@dataclasses.dataclass
class Run:
    """A validated run: the task, the planner, the outputs, and what went wrong writing them."""

    task: object
    planner: object
    mpc_config: MpcConfig | None
    recorder: object | None
    json_path: Path | None
    initial_mean: np.ndarray
    failure: Exception | None = None
    recording_path: Path | None = None

    @property
    def on_stuck(self):
        """What an interruption stuck in compiled code runs before the process ends: closing the
        recording, or nothing when the run records none (its one line then mentions none)."""
        return self.close_recording if self.recorder is not None else None

    def close_recording(self) -> None:
        """Closes the recording (footer written); a write error becomes the run's `failure`."""
        from mjx_mppi.recording._file import RecordingWriteError

        try:
            if self.recorder is not None:
                self.recorder.close()
        except RecordingWriteError as exc:
            self.failure = self.failure or exc

    def discard_recording(self) -> None:
        """Closes the recording and removes its file: a run refused after the file was created
        (a check that needs the compiled planner) leaves no output behind."""
        self.close_recording()
        if self.recording_path is not None:
            self.recording_path.unlink(missing_ok=True)


def _input_files(task: str) -> list[Path]:
    """The files a run reads: the task file, its MJCF and what the MJCF includes or loads;
    none when the task file cannot be read (loading it says why)."""
    from mjx_mppi._errors import TaskError
    from mjx_mppi.tasks._file import task_files

    try:
        task_file, model = task_files(task)
    except (TaskError, OSError, ValueError, KeyError, TypeError):
        return []
    return [task_file, *mjcf_files(model)]


def setup(args: argparse.Namespace) -> Run:
    """Validate every input (paths, task, hyperparameters), then build the planner and the
    recorder: the first output file is created here, after every check."""
    targets = check_targets(
        {"--record": args.record, "--json": args.json}, _input_files(args.task), force=args.force
    )
    viewer_url = check_viewer_url(args.connect)
    _check_extras(recording=targets["--record"] is not None or viewer_url is not None)
    if args.max_logged_samples < 0:
        raise CliError(f"--max-logged-samples must be >= 0, got {args.max_logged_samples}")
    if args.record_every < 1:
        raise CliError(f"--record-every must be >= 1, got {args.record_every}")
    # stdout is the command's result: no Warp banner (a task for Warp starts it at load)
    backend.quiet_warp()
    task = _load_task(args)
    initial_mean = _initial_ctrl(args, task)
    settings = _settings(args, initial_mean)
    mpc_config = settings.mpc if args.command == "mpc" else None
    recording = targets["--record"] is not None or viewer_url is not None
    if recording and not (mpc_config is not None and mpc_config.plant == "mjx"):
        settings = settings.replace(
            logged_samples=min(args.max_logged_samples, settings.sampling.num_samples)
        )
    if (
        mpc_config is not None
    ):  # the episode's memory, before anything compiles or any output file is opened
        from mjx_mppi.core._sizes import check_episode

        check_episode(
            task, settings.sampling, settings.execution, mpc_config.max_steps, mpc_config.plant
        )
    for option, path in targets.items():
        if path is not None:
            probe_directory(option, path)
    planner = settings.planner(task)
    if mpc_config is not None:  # the goal test's names and coordinates against the model
        from mjx_mppi.mpc._episode import make_goal

        make_goal(task, mpc_config)
    # The constant step's rule (lipschitz, diameter: a refusal such as zero weights) runs
    # before the recording's file exists.
    planner.lipschitz  # noqa: B018
    return Run(
        task,
        planner,
        mpc_config,
        _recorder(args, targets["--record"], viewer_url, task, planner, mpc_config),
        targets["--json"],
        initial_mean,
        recording_path=targets["--record"],
    )


# The command line's planner options, by their [planner] names (dest of the parser's flags).
_PLANNER_FLAGS = (
    "num_samples",
    "iterations",
    "temperature",
    "sigma",
    "step_size",
    "eta",
    "tolerance",
    "seed",
    "antithetic",
    "plan_choice",
    "family",
    "backend",
    "algorithm",
    "elite_fraction",
    "smoothing",
    "sigma_min",
    "sigma_max",
    "knots",
    "spline",
    "deadline_ms",
)


def _settings(args: argparse.Namespace, initial_mean: np.ndarray):
    """The task file's settings with the command line's flags on top. Sharding is on where
    ``devices.shard_by_default`` says so (with the JAX backend) unless ``--[no-]shard-samples``
    says otherwise, whatever the file says."""
    from mjx_mppi._settings import load_settings

    options = {k: getattr(args, k) for k in _PLANNER_FLAGS}
    if args.command == "mpc":
        options.update(
            max_steps=args.max_steps,
            goal_tolerance=args.goal_tolerance,
            plant=args.plant,
            initial_mean=initial_mean,
            on_infeasible=args.on_infeasible,
            hold_steps=args.hold_steps,
            stop_at_goal=args.stop_at_goal,
            realtime=args.realtime,
            compensate_delay=args.compensate_delay,
        )
    settings = load_settings(args.task, **options, shard_samples=bool(args.shard_samples))
    if (
        args.shard_samples is None
        and settings.execution.backend != "warp"
        and devices.shard_by_default(settings.sampling.num_samples)
    ):
        settings = settings.replace(shard_samples=True)
    return settings


def _check_extras(recording: bool) -> None:
    """The command's optional dependencies (the ``cli`` extra: tqdm for progress, CVXPY for the
    QP optimum, rerun-sdk when recording), refused in one line before any work."""
    needed = ["tqdm", "cvxpy"] + (["rerun"] if recording else [])
    missing = [name for name in needed if not has_module(name)]
    if missing:
        raise MissingExtraError(
            f"the mjx-mppi command needs {', '.join(missing)}, which "
            f"{'is' if len(missing) == 1 else 'are'} not installed: pip install 'mjx-mppi[cli]'"
        )


def _recorder(args, path: Path | None, viewer_url: str | None, task, planner, mpc_config):
    """The `Recorder` of the run (None when nothing is recorded); creates the ``.rrd`` file."""
    if path is None and viewer_url is None:
        return None
    from mjx_mppi.recording._recorder import Recorder

    try:
        return Recorder.for_task(
            path,
            task,
            every=args.record_every,
            connect=viewer_url,
            max_logged_samples=max(planner.execution.logged_samples, 1),
            mpc_metrics=MPC_METRICS if mpc_config is not None else (),
        )
    except ConnectionError as exc:
        raise CliError(f"--connect: {exc}") from None
