"""The ``mjx-mppi`` command.

``mjx-mppi plan TASK``  trajectory optimisation on a task file or a bundled task name.
``mjx-mppi mpc TASK``   a receding-horizon closed-loop episode.
``mjx-mppi tasks``      list the bundled tasks.

Compiled programs are kept in JAX's persistent compilation cache (``~/.cache/mjx_mppi/jax``,
or ``$MJX_MPPI_COMPILATION_CACHE``; set it to ``off`` to disable), so a second run of the same
plan skips most compilation (docs/BENCHMARKS.md). It is switched on in ``main``, never at import.

Everything the user passes is validated (task, hyperparameters, output paths:
``mjx_mppi._outputs``) before any output file is created or anything compiled; a bad input exits
with status 2 and a one-line message on stderr. The summary is printed before the files are
written; a file that cannot be written (a full disk) is one line and status 2 too. SIGINT and
SIGTERM end a run within a second or two with status 130 or 143 (``mjx_mppi.cli._interrupts``): the
summary of what ran, its JSON and a closed recording when anything ran, one line on stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from mjx_mppi._errors import ConfigError
from mjx_mppi.cli._interrupts import Interrupts
from mjx_mppi.cli._parser import build_parser
from mjx_mppi.cli._programs import cache_location
from mjx_mppi.cli._reproduce import config_fields
from mjx_mppi.cli._setup import MPC_METRICS, Run, setup
from mjx_mppi.cli._summary import (
    acceptance_hint,
    cause_hint,
    check_viewer_url,
    device_fields,
    no_result,
    print_mpc_summary,
    print_plan_summary,
    qp_gap,
    qp_optimum,
    setting_fields,
    update_fields,
    write_json,
)
from mjx_mppi.sim import _devices as devices

EXIT_BAD_INPUT = (
    2  # also an output that could not be written; 130 / 143 when interrupted (interrupts.py)
)
EXIT_NO_RESULT = (
    3  # the run finished but left nothing to use (summary.no_result: every update skipped, ...)
)


def _enable_compilation_cache() -> None:
    """JAX's persistent compilation cache for this process (never set at import)."""
    import jax

    location = cache_location()
    if location is None:
        return
    jax.config.update("jax_compilation_cache_dir", str(location))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _progress(total: int, quiet: bool):
    """A tqdm progress bar on stderr (disabled by ``--quiet``)."""
    from tqdm import tqdm

    return tqdm(total=total, unit="it", disable=quiet, file=sys.stderr, dynamic_ncols=True)


def run_mpc_command(args: argparse.Namespace, run: Run, interrupts: Interrupts) -> dict:
    """One closed-loop episode of the validated ``run``; returns the summary dict."""
    from mjx_mppi.cli._programs import prepare_mpc
    from mjx_mppi.mpc._loop import run_mpc
    from mjx_mppi.recording._file import RecordingWriteError

    planner, mpc_config, recorder = run.planner, run.mpc_config, run.recorder
    interrupts.set_phase("compiling", on_stuck=run.on_stuck)
    started = time.perf_counter()
    fields = config_fields(args, run)
    stored_program = prepare_mpc(run, fields)
    preparing = time.perf_counter() - started
    with _progress(mpc_config.max_steps, args.quiet) as bar:

        def on_step(step, result, info):
            """After each MPC step: record it, advance the bar, stop here if a signal arrived."""
            interrupts.set_phase("running MPC", on_stuck=run.on_stuck)
            # A real-time episode is recorded after it ends: logging here would take the
            # plant loop's time.
            if recorder is not None and run.failure is None and not mpc_config.realtime:
                logged = result.diagnostics if planner.execution.logged_samples else None
                try:
                    # The step that stopped the episode (nothing applied) keeps its
                    # diagnostics in the recording; the executed path ends before it.
                    recorder.log_iterations(result.diagnostics, logged, mpc_step=step)
                    if info["applied"]:
                        recorder.log_mpc_step(
                            step,
                            info["body_pos"],
                            result.body_pos,
                            {k: info[k] for k in MPC_METRICS},
                            qpos=info["qpos"],
                            plan_qpos=result.qpos,
                            params=result.state.params,
                        )
                except RecordingWriteError as exc:
                    run.failure = exc
                    # ends the episode as Ctrl-C does, keeping the steps done
                    raise KeyboardInterrupt from None
            bar.update(int(info["applied"]))
            bar.set_postfix(cost=f"{info['plan_cost']:.4g}", clearance=f"{info['clearance']:.3g}")
            interrupts.check()

        episode = run_mpc(planner, mpc_config, on_step=on_step)
        if episode.reason.startswith("interrupted"):
            interrupts.taken()
        if recorder is not None and mpc_config.plant == "mjx":
            _record_mjx_episode(run, episode)
            bar.update(episode.steps)
        if recorder is not None and mpc_config.realtime:
            _record_realtime_episode(run, episode)
    summary = {
        "task": run.task.name,
        "plant": mpc_config.plant,
        "iterations_per_step": planner.sampling.iterations,
        "plan_choice": planner.sampling.plan_choice,
        "on_infeasible": mpc_config.on_infeasible,
        "hold_steps": mpc_config.hold_steps,
        "stop_at_goal": mpc_config.stop_at_goal,
        "realtime": mpc_config.realtime,
        "deadline_ms": planner.sampling.deadline_ms,
        "control_period_s": planner.control_period_s,
    }
    summary.update(device_fields(planner))
    summary.update(setting_fields(planner, run.initial_mean))
    summary.update(episode.metrics())
    # The stored program was read (or traced and stored) before the episode: its time is part
    # of the compilation.
    summary["compile_time_s"] += preparing
    summary["traced_program"] = stored_program
    if run.failure is not None:
        summary.update(
            success=False,
            reason=f"stopped after {episode.steps} MPC steps: the recording could not be written",
            recording_error=str(run.failure),
        )
    summary["acceptance_hint"] = cause_hint(
        run.task, planner, episode.acceptance, summary["infeasible_by_cause"]
    ) or acceptance_hint(
        summary["mean_acceptance"], summary["infeasible_by_cause"], run.task, planner.algorithm
    )
    summary["executed_qpos"] = episode.qpos.tolist()
    # The decision controls the plant received, one row per MPC step (clipped under "clip").
    summary["executed_controls"] = np.asarray(episode.controls).tolist()
    summary["no_result"] = no_result(summary)
    summary.update(_recording_fields(args))
    summary.update(_configuration(args, run, fields))
    return summary


def _record_mjx_episode(run: Run, episode) -> None:
    """Logs the MJX plant's episode, one program run, step by step after it ran."""
    from mjx_mppi.recording._file import RecordingWriteError

    try:
        for step in range(episode.steps):
            _log_episode_step(run, episode, step)
    except RecordingWriteError as exc:
        run.failure = exc


def _record_realtime_episode(run: Run, episode) -> None:
    """Logs a real-time episode after it ran: each replan's iterations at the MPC step during
    which its plan was published, each MPC step, both on the ``wall_time`` timeline too."""
    from mjx_mppi.recording._file import RecordingWriteError

    stats, period = episode.realtime, run.planner.control_period_s
    logged = run.planner.execution.logged_samples
    replans = list(stats.replans)
    try:
        for step in range(episode.steps):
            while replans and replans[0].published < (step + 1) * period:
                replan = replans.pop(0)
                diagnostics = replan.result.diagnostics
                run.recorder.log_iterations(
                    diagnostics,
                    diagnostics if logged else None,
                    mpc_step=step,
                    wall_time=replan.published,
                )
            _log_episode_step(run, episode, step, wall_time=stats.step_wall_times[step])
    except RecordingWriteError as exc:
        run.failure = exc


def _log_episode_step(run: Run, episode, step: int, wall_time: float | None = None) -> None:
    """Logs MPC step ``step`` of a finished episode (the MJX plant's, a real-time one's)."""
    metrics = dict(
        plan_cost=episode.plan_cost[step],
        acceptance=episode.acceptance[step],
        solve_time=episode.step_time[step],
        clearance=episode.clearance[step],
        fallback=float(episode.plan_fallback[step]),
    )
    run.recorder.log_mpc_step(
        step,
        episode.body_pos[: step + 2],
        episode.plan_body_pos[step],
        metrics,
        qpos=episode.qpos[step + 1],
        wall_time=wall_time,
    )


def _configuration(args: argparse.Namespace, run: Run, fields: dict | None = None) -> dict:
    """The summary's ``config``, ``versions`` and ``device`` (``cli._reproduce``; ``fields`` when
    already made), also sent to the recording as its properties."""
    from mjx_mppi.recording._file import RecordingWriteError

    fields = config_fields(args, run) if fields is None else fields
    if run.recorder is not None and run.failure is None:
        try:
            run.recorder.log_properties(fields)
        except RecordingWriteError as exc:
            run.failure = exc
    return fields


def _recording_fields(args: argparse.Namespace) -> dict:
    """Where the run was recorded: the file and/or the live viewer (none if not recorded)."""
    fields = {} if args.record is None else {"recording": str(args.record)}
    return fields | ({} if args.connect is None else {"viewer": check_viewer_url(args.connect)})


def run_plan(args: argparse.Namespace, run: Run, interrupts: Interrupts) -> dict:
    """Plans the validated ``run``; returns the summary dict."""
    from mjx_mppi.cli._programs import prepare_plan
    from mjx_mppi.mpc._episode import infeasible_by_cause

    planner = run.planner
    t0 = time.perf_counter()
    interrupts.set_phase("compiling", on_stuck=run.on_stuck)
    fields = config_fields(args, run)
    stored = prepare_plan(run, fields)
    state = planner.init(run.initial_mean)
    # Compiled (and CVXPY imported) now, not after the last iteration, so that an interrupted
    # plan is summarised at once.
    for prepare in (planner.choose, planner.local_lipschitz):
        interrupts.check()
        prepare(state)
    interrupts.check()
    f_star = qp_optimum(run.task)
    state, chunks, interrupted = _plan_chunks(run, state, interrupts, args.quiet)
    diagnostics = type(chunks[0])(*(np.concatenate(field) for field in zip(*chunks)))
    result = planner.result(
        planner.summarize(state, diagnostics, len(diagnostics.free_energy)), state
    )
    if run.recorder is not None and run.failure is None:
        _log_plan(run, result)
    stopped = {} if run.failure is None else {"recording_error": str(run.failure)}
    summary = {
        "task": run.task.name,
        "plan_choice": planner.sampling.plan_choice,
        "applied": result.source,
        "final_cost": result.cost,
        "feasible": result.feasible,
        "mean_cost": result.final_mean_cost,
        "mean_feasible": result.final_mean_feasible,
        "best_sample_cost": result.best_sample_cost,
        "iterations": result.iterations,
        "converged": result.converged,
        "mean_acceptance": float(np.mean(result.diagnostics.acceptance)),
        "infeasible_by_cause": infeasible_by_cause(
            result.diagnostics.infeasible_samples / planner.sampling.num_samples
        ),
        "final_grad_norm": float(result.diagnostics.grad_norm[-1]),
        "step_size_policy": planner.algorithm.step_policy,
        "step_size": float(result.diagnostics.step_size[-1]),
        "lipschitz": planner.lipschitz,
        "lipschitz_local": float(planner.local_lipschitz(state)),
        "final_sigma": float(np.sqrt(np.mean(np.asarray(state.family.covariance(state.theta))))),
        "wall_time_s": time.perf_counter() - t0,
        "interrupted": interrupted,
        **update_fields(result.diagnostics.status),
        "controls": result.controls.tolist(),
        **device_fields(planner),
        **setting_fields(planner, run.initial_mean),
        **stopped,
    }
    summary["acceptance_hint"] = cause_hint(
        run.task, planner, result.diagnostics.acceptance, summary["infeasible_by_cause"]
    ) or acceptance_hint(
        summary["mean_acceptance"], summary["infeasible_by_cause"], run.task, planner.algorithm
    )
    summary.update(
        qp_gap(
            f_star,
            {
                "optimality_gap": result.cost,
                "mean_gap": result.final_mean_cost,
                "best_sample_gap": result.best_sample_cost,
            },
        )
    )
    summary["no_result"] = no_result(summary)
    summary["traced_programs"] = {k: v.outcomes for k, v in stored.items()}
    summary.update(_recording_fields(args))
    summary.update(_configuration(args, run, fields))
    return summary


def _log_plan(run: Run, result) -> None:
    """Logs the chosen plan; a write error becomes the run's `failure`."""
    from mjx_mppi.recording._file import RecordingWriteError

    try:
        run.recorder.log_plan(result.qpos, result.state.params)
    except RecordingWriteError as exc:
        run.failure = exc


def _plan_chunks(run: Run, state, interrupts: Interrupts, quiet: bool):
    """Runs the plan from ``state`` in chunks, recording each; ``(state, chunks, interrupted)``.
    A signal or a recording that cannot be written keeps what ran (``Interrupted`` again if
    nothing did)."""
    from mjx_mppi.recording._file import RecordingWriteError

    planner, recorder, chunks = run.planner, run.recorder, []
    try:
        with _progress(planner.sampling.iterations, quiet) as bar:
            # Chunks of about half a second, so a signal is answered within the watchdog's
            # grace however slow an iteration of the scene is.
            for state, diagnostics in planner.run_chunks(state, seconds=0.5):
                interrupts.set_phase("planning", on_stuck=run.on_stuck)
                chunks.append(diagnostics)
                if recorder is not None:
                    recorder.log_iterations(
                        diagnostics, diagnostics if planner.execution.logged_samples else None
                    )
                bar.update(len(diagnostics.free_energy))
                bar.set_postfix(cost=f"{float(diagnostics.mean_cost[-1]):.4g}")
                interrupts.check()
    except RecordingWriteError as exc:
        run.failure = exc
        return state, chunks, False
    except KeyboardInterrupt:
        if not chunks:
            raise
        interrupts.taken()
        return state, chunks, True
    return state, chunks, False


def _finish(args: argparse.Namespace, run: Run, summary: dict, interrupts: Interrupts) -> int:
    """Prints the summary, then writes the JSON and closes the recording (a signal now waits
    for them); the exit status, with one line on stderr for anything but success."""
    interrupts.set_phase("writing")
    (print_mpc_summary if args.command == "mpc" else print_plan_summary)(summary)
    sys.stdout.flush()
    interrupted = (
        summary["interrupted"]
        if args.command == "plan"
        else summary["reason"].startswith("interrupted")
    )
    interrupted = interrupted or interrupts.signum is not None
    if (
        summary["acceptance_hint"] and not interrupted and not summary["no_result"]
    ):  # no_result says it too
        print(f"mjx-mppi: warning: {summary['acceptance_hint']}", file=sys.stderr)
    try:
        write_json(run.json_path, summary)
    except ConfigError as exc:
        run.failure = run.failure or exc
    run.close_recording()
    if run.failure is not None:
        print(f"mjx-mppi: error: {' '.join(str(run.failure).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if interrupted or interrupts.signum is not None:  # a signal while writing counts too
        print(
            f"mjx-mppi: {interrupts.describe()}: the summary above covers what ran"
            + ("" if run.json_path is None else f", written to {run.json_path}"),
            file=sys.stderr,
        )
        return interrupts.exit_status or 130
    if summary["no_result"]:
        print(f"mjx-mppi: error: {summary['no_result']}", file=sys.stderr)
        return EXIT_NO_RESULT
    return 0


def _run(args: argparse.Namespace, interrupts: Interrupts) -> int:
    """Validates, runs and reports one ``plan`` or ``mpc`` command; the exit status."""
    interrupts.set_phase("loading the task")
    run = setup(args)
    try:
        interrupts.check()
        summary = (run_mpc_command if args.command == "mpc" else run_plan)(args, run, interrupts)
    except ConfigError:
        run.discard_recording()  # a refused run leaves no output file
        raise
    except BaseException:
        run.close_recording()
        raise
    return _finish(args, run, summary, interrupts)


def main(argv: list[str] | None = None) -> int:
    """Run ``mjx-mppi`` with ``argv``; the exit status (2 for bad input or an output that could
    not be written, 3 for a run that left nothing to use, 130 / 143 when interrupted by SIGINT /
    SIGTERM)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    if args.command == "rerun":
        from mjx_mppi.cli._reproduce import rerun_argv

        try:
            return main(rerun_argv(args))
        except ConfigError as exc:
            print(f"mjx-mppi: error: {' '.join(str(exc).split())}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if args.command in ("plan", "mpc"):
        # The command line's own options (the command and the task left out), for the summary.
        rest = argv[argv.index(args.command) + 1 :]
        args.options = rest[: rest.index(args.task)] + rest[rest.index(args.task) + 1 :]
    if args.command == "tasks":
        from mjx_mppi.tasks._file import bundled_tasks

        print("\n".join(bundled_tasks()))
        return 0
    _enable_compilation_cache()
    with Interrupts() as interrupts:
        try:
            return _run(args, interrupts)
        except ConfigError as exc:
            print(f"mjx-mppi: error: {' '.join(str(exc).split())}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except KeyboardInterrupt:
            interrupts.taken()
            print(
                f"mjx-mppi: {interrupts.describe()}: nothing ran to summarise"
                + ("" if args.record is None else "; the recording is closed"),
                file=sys.stderr,
            )
            return interrupts.exit_status or 130


def console_main() -> int:
    """The ``mjx-mppi`` console script: ``main`` with every CPU core in use for ``plan`` and
    ``mpc`` (``devices.use_every_cpu_core``) and, where warp-lang is installed, JAX's GPU
    preallocation off (``devices.leave_room_for_warp``), then ``os._exit`` with its status."""
    argv = sys.argv[1:]
    if argv[:1] in (["plan"], ["mpc"], ["rerun"]):
        try:
            devices.use_every_cpu_core()
            devices.leave_room_for_warp()
        except ConfigError as exc:
            print(f"mjx-mppi: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    status = main(argv)
    # Everything is written and closed: end now. The interpreter's own shutdown (MuJoCo Warp's
    # native libraries unloading) takes seconds, and a signal then met Python's defaults again
    # (death by SIGTERM, a KeyboardInterrupt traceback from an atexit callback).
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
