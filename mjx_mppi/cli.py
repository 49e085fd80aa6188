"""The ``mjx-mppi`` command.

``mjx-mppi plan TASK``  trajectory optimisation on a task file or a bundled task name.
``mjx-mppi mpc TASK``   a receding-horizon closed-loop episode.
``mjx-mppi tasks``      list the bundled tasks.

Compiled programs are kept in JAX's persistent compilation cache (``~/.cache/mjx_mppi/jax``,
or ``$MJX_MPPI_COMPILATION_CACHE``; set it to ``off`` to disable), so a second run of the same
plan skips most compilation (docs/BENCHMARKS.md). It is switched on in ``main``, never at import.

Everything the user passes is validated (task, hyperparameters, output paths) before anything
is compiled; a bad input exits with status 2 and a one-line message on stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from mjx_mppi import backend, devices
from mjx_mppi.cli_parser import build_parser
from mjx_mppi.config import MpcConfig, PlannerConfig
from mjx_mppi.errors import ConfigError
from mjx_mppi.summary import (
    CliError, acceptance_hint, check_output_path, check_viewer_url, device_fields, no_result, print_mpc_summary,
    print_plan_summary, qp_gap, setting_fields, update_fields, write_json,
)

EXIT_BAD_INPUT = 2
EXIT_NO_RESULT = 3  # the run finished but left nothing to use (summary.no_result: every update skipped, ...)
EXIT_INTERRUPTED = 130  # the shell's convention for SIGINT; the summary is still printed


def _enable_compilation_cache() -> None:
    """JAX's persistent compilation cache for this process (never set at import)."""
    import jax

    location = os.environ.get("MJX_MPPI_COMPILATION_CACHE", str(Path.home() / ".cache" / "mjx_mppi" / "jax"))
    if location.lower() == "off":
        return
    jax.config.update("jax_compilation_cache_dir", location)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _progress(total: int, quiet: bool):
    """A tqdm progress bar on stderr (disabled by ``--quiet``)."""
    from tqdm import tqdm

    return tqdm(total=total, unit="it", disable=quiet, file=sys.stderr, dynamic_ncols=True)


def _load_task(args: argparse.Namespace):
    """The task file with ``--horizon``, ``--controls`` and ``--control-period`` applied; a line
    about its model (``model_check.ModelWarning``: a cleared flag, a compiler warning) is printed
    as one line on stderr."""
    import warnings

    from mjx_mppi import validate
    from mjx_mppi.model_check import ModelWarning
    from mjx_mppi.task_file import load_task

    for flag, value in (("--horizon", args.horizon), ("--control-period", args.control_period)):
        if value is not None:
            validate.integer(flag, value, 1, CliError)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ModelWarning)
        task = load_task(args.task, horizon=args.horizon, control_bounds=args.control_bounds,
                         control_period=args.control_period)
    for warning in caught:
        if issubclass(warning.category, ModelWarning):
            print(f"mjx-mppi: warning: {' '.join(str(warning.message).split())}", file=sys.stderr)
        else:
            warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
    return task


def _initial_ctrl(args: argparse.Namespace, task) -> np.ndarray:
    """The first mean (T, nu): ``--initial-ctrl`` held over the horizon, else the task's ``ctrl0``."""
    from mjx_mppi import validate

    if args.initial_ctrl is None:
        return task.ctrl0
    try:
        values = [float(v) for v in args.initial_ctrl.split(",")]
    except ValueError:
        raise CliError(f"--initial-ctrl must be {task.nu} comma-separated number{'s' * (task.nu != 1)} (one per decision actuator), "
                       f"got {args.initial_ctrl!r}") from None
    return validate.control_sequence("--initial-ctrl", values, task.horizon, task.ctrl_lower, task.ctrl_upper,
                                     reject=task.control_bounds == "reject", error=CliError)


def _setup(args: argparse.Namespace):
    """Validate every input (paths, task, hyperparameters) and build the planner and recorder."""
    import dataclasses

    from mjx_mppi.planner import Planner

    record_path = check_output_path(args.record, "--record")
    viewer_url = check_viewer_url(args.connect)
    json_path = check_output_path(args.json, "--json")
    if args.max_logged_samples < 0:
        raise CliError(f"--max-logged-samples must be >= 0, got {args.max_logged_samples}")
    if args.record_every < 1:
        raise CliError(f"--record-every must be >= 1, got {args.record_every}")
    task = _load_task(args)
    initial_mean = _initial_ctrl(args, task)
    overrides = {
        k: getattr(args, k)
        for k in (
            "num_samples", "iterations", "temperature", "sigma", "step_size", "eta", "tolerance", "seed", "antithetic",
            "plan_choice", "shard_samples", "family", "backend", "algorithm", "elite_fraction", "smoothing",
            "sigma_min", "sigma_max", "knots", "spline",
        )
    }
    config = PlannerConfig.for_task(task, **{**overrides, "shard_samples": bool(overrides["shard_samples"])})
    if overrides["shard_samples"] is None and config.backend == "jax" and devices.shard_by_default(config.num_samples):
        config = dataclasses.replace(config, shard_samples=True)
    if config.backend == "warp":
        backend.quiet_warp()
    mpc_config = None
    if args.command == "mpc":
        mpc_config = MpcConfig.for_task(
            task, max_steps=args.max_steps, goal_tolerance=args.goal_tolerance, plant=args.plant,
            initial_mean=initial_mean,
        )
    recording = record_path is not None or viewer_url is not None
    if recording and not (mpc_config is not None and mpc_config.plant == "mjx"):
        config = dataclasses.replace(config, logged_samples=min(args.max_logged_samples, config.num_samples))
    if mpc_config is not None:  # the episode's memory, before anything compiles or any output file is opened
        from mjx_mppi.sizes import check_episode

        check_episode(task, config, mpc_config)
    planner = Planner(task, config)
    recorder = None
    if recording:
        from mjx_mppi.record import Recorder

        try:
            recorder = Recorder.for_task(
                record_path, task, every=args.record_every, connect=viewer_url,
                max_logged_samples=max(config.logged_samples, 1),
                mpc_metrics=MPC_METRICS if mpc_config is not None else (),
            )
        except ConnectionError as exc:
            raise CliError(f"--connect: {exc}") from None
    return task, planner, mpc_config, recorder, json_path, initial_mean


MPC_METRICS = ("plan_cost", "acceptance", "solve_time", "clearance")


def run_mpc_command(args: argparse.Namespace) -> dict:
    """Validate everything, then run one closed-loop episode; returns the summary dict."""
    from mjx_mppi.mpc import run_mpc

    task, planner, mpc_config, recorder, json_path, initial_mean = _setup(args)
    try:
        with _progress(mpc_config.max_steps, args.quiet) as bar:

            def on_step(step, result, info):
                if recorder is not None:
                    logged = result.diagnostics if planner.config.logged_samples else None
                    recorder.log_iterations(result.diagnostics, logged, mpc_step=step)
                    metrics = {k: info[k] for k in MPC_METRICS}
                    recorder.log_mpc_step(step, info["body_pos"], result.body_pos, metrics, qpos=info["qpos"],
                                          plan_qpos=result.qpos, params=result.state.params)
                bar.update(1)
                bar.set_postfix(cost=f"{info['plan_cost']:.4g}", clearance=f"{info['clearance']:.3g}")

            episode = run_mpc(planner, mpc_config, on_step=on_step)
            if recorder is not None and mpc_config.plant == "mjx":
                for step in range(episode.steps):
                    metrics = dict(
                        plan_cost=episode.plan_cost[step],
                        acceptance=episode.acceptance[step],
                        solve_time=episode.step_time[step],
                        clearance=episode.clearance[step],
                    )
                    recorder.log_mpc_step(step, episode.body_pos[: step + 2], episode.plan_body_pos[step], metrics,
                                          qpos=episode.qpos[step + 1])
                bar.update(episode.steps)
    finally:
        if recorder is not None:
            recorder.close()
    summary = {"task": task.name, "plant": mpc_config.plant, "iterations_per_step": planner.config.iterations,
               "plan_choice": planner.config.plan_choice}
    summary.update(device_fields(planner))
    summary.update(setting_fields(planner, initial_mean))
    summary.update(episode.metrics())
    summary["acceptance_hint"] = acceptance_hint(summary["mean_acceptance"], summary["infeasible_by_cause"], task,
                                                 planner.config)
    summary["executed_qpos"] = episode.qpos.tolist()
    summary["no_result"] = no_result(summary)
    summary.update(_recording_fields(args))
    write_json(json_path, summary)
    return summary


def _recording_fields(args: argparse.Namespace) -> dict:
    """Where the run was recorded: the file and/or the live viewer (none if not recorded)."""
    fields = {} if args.record is None else {"recording": str(args.record)}
    return fields | ({} if args.connect is None else {"viewer": check_viewer_url(args.connect)})


def run_plan(args: argparse.Namespace) -> dict:
    """Validate everything, then plan; returns the summary dict."""
    from mjx_mppi.episode import infeasible_by_cause
    task, planner, _, recorder, json_path, initial_mean = _setup(args)
    config = planner.config
    t0 = time.perf_counter()
    try:
        state, chunks, interrupted = _plan_chunks(planner, planner.init(initial_mean), recorder, args.quiet)
        diagnostics = type(chunks[0])(*(np.concatenate(field) for field in zip(*chunks)))
        result = planner.result(planner.summarize(state, diagnostics, len(diagnostics.free_energy)), state)
        if recorder is not None:
            recorder.log_plan(result.qpos, result.state.params)
    finally:
        if recorder is not None:
            recorder.close()
    elapsed = time.perf_counter() - t0
    summary = {
        "task": task.name,
        "plan_choice": config.plan_choice,
        "applied": result.source,
        "final_cost": result.cost,
        "feasible": result.feasible,
        "mean_cost": result.final_mean_cost,
        "mean_feasible": result.final_mean_feasible,
        "best_sample_cost": result.best_sample_cost,
        "iterations": result.iterations,
        "converged": result.converged,
        "mean_acceptance": float(np.mean(result.diagnostics.acceptance)),
        "infeasible_by_cause": infeasible_by_cause(result.diagnostics.infeasible_samples / config.num_samples),
        "final_grad_norm": float(result.diagnostics.grad_norm[-1]),
        "step_size_policy": config.step_size,
        "step_size": float(result.diagnostics.step_size[-1]),
        "lipschitz": planner.lipschitz,
        "lipschitz_local": float(planner.local_lipschitz(state)),
        "final_sigma": float(np.sqrt(np.mean(np.asarray(state.family.covariance(state.theta))))),
        "wall_time_s": elapsed,
        "interrupted": interrupted,
        **update_fields(result.diagnostics.status),
        "controls": result.controls.tolist(),
        **device_fields(planner),
        **setting_fields(planner, initial_mean),
    }
    summary["acceptance_hint"] = acceptance_hint(summary["mean_acceptance"], summary["infeasible_by_cause"], task, config)
    summary.update(qp_gap(task, {"optimality_gap": result.cost, "mean_gap": result.final_mean_cost,
                                 "best_sample_gap": result.best_sample_cost}))
    summary["no_result"] = no_result(summary)
    summary.update(_recording_fields(args))
    write_json(json_path, summary)
    return summary


def _plan_chunks(planner, state, recorder, quiet: bool):
    """Runs the plan from ``state`` in chunks, recording each; ``(state, chunks, interrupted)``.
    Ctrl-C keeps what ran (``KeyboardInterrupt`` again if nothing did)."""
    config, chunks = planner.config, []
    try:
        with _progress(config.iterations, quiet) as bar:
            for state, diagnostics in planner.run_chunks(state):
                chunks.append(diagnostics)
                if recorder is not None:
                    recorder.log_iterations(diagnostics, diagnostics if config.logged_samples else None)
                bar.update(len(diagnostics.free_energy))
                bar.set_postfix(cost=f"{float(diagnostics.mean_cost[-1]):.4g}")
    except KeyboardInterrupt:
        # Ctrl-C: keep what ran; the recording is closed (footer written) by the caller.
        if not chunks:
            raise
        return state, chunks, True
    return state, chunks, False


def main(argv: list[str] | None = None) -> int:
    """Run ``mjx-mppi`` with ``argv``; the exit status (2 for bad input, 130 when interrupted)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    if args.command in ("plan", "mpc"):
        _enable_compilation_cache()
    try:
        if args.command == "tasks":
            from mjx_mppi.task_file import bundled_tasks

            print("\n".join(bundled_tasks()))
            return 0
        if args.command == "mpc":
            summary = run_mpc_command(args)
            print_mpc_summary(summary)
            interrupted = summary["reason"].startswith("interrupted")
        else:
            summary = run_plan(args)
            print_plan_summary(summary)
            interrupted = summary["interrupted"]
        if interrupted:
            return EXIT_INTERRUPTED
        if summary["no_result"]:  # the hint is part of it
            print(f"mjx-mppi: error: {summary['no_result']}", file=sys.stderr)
            return EXIT_NO_RESULT
        if summary["acceptance_hint"]:
            print(f"mjx-mppi: warning: {summary['acceptance_hint']}", file=sys.stderr)
        return 0
    except ConfigError as exc:
        print(f"mjx-mppi: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT


def console_main() -> int:
    """The ``mjx-mppi`` console script: ``main`` with every CPU core in use for ``plan`` and
    ``mpc`` (``devices.use_every_cpu_core``)."""
    argv = sys.argv[1:]
    if argv[:1] in (["plan"], ["mpc"]):
        try:
            devices.use_every_cpu_core()
        except ConfigError as exc:
            print(f"mjx-mppi: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    return main(argv)


if __name__ == "__main__":
    sys.exit(console_main())
