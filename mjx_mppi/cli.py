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
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from mjx_mppi import devices
from mjx_mppi.config import STEP_SIZE_POLICIES, MpcConfig, PlannerConfig
from mjx_mppi.errors import ConfigError

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # the shell's convention for SIGINT; the summary is still printed


class CliError(ConfigError):
    """A bad command-line input (e.g. an unwritable output path)."""


def _check_output_path(path: str | None, option: str) -> Path | None:
    """Fail now, not after compiling, if ``path`` cannot be written."""
    if path is None:
        return None
    out = Path(path)
    if out.is_dir():
        raise CliError(f"{option} {path}: is a directory; give a file path such as {out / 'run.rrd'}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise CliError(f"{option} {path}: directory {str(parent)!r} does not exist; create it first")
    existed = out.exists()
    try:
        # A real write probe: permission bits say nothing for root or read-only mounts.
        with open(out, "a"):
            pass
    except OSError as exc:
        raise CliError(f"{option} {path}: not writable ({exc.strerror}); choose a path in a writable directory") from None
    if not existed:
        out.unlink()
    return out


def _defaults(config_class) -> dict:
    import dataclasses

    return {f.name: f.default for f in dataclasses.fields(config_class)}


def _planner_options(parser: argparse.ArgumentParser) -> None:
    d = _defaults(PlannerConfig)

    def default(name: str) -> str:
        return f"(default: the task file's [planner] {name}, else {d[name]})"

    g = parser.add_argument_group("planner")
    g.add_argument("--samples", type=int, dest="num_samples", metavar="N", help=f"samples per iteration {default('num_samples')}")
    g.add_argument("--iterations", type=int, metavar="K", help=f"most inner iterations per plan {default('iterations')}")
    g.add_argument("--temperature", type=float, metavar="TAU", help=f"temperature tau > 0 {default('temperature')}")
    g.add_argument("--sigma", type=float, help=f"sampling standard deviation > 0 {default('sigma')}")
    g.add_argument(
        "--step-size",
        choices=STEP_SIZE_POLICIES,
        dest="step_size",
        help="step-size policy: mppi (eta=1), fixed (--eta), lipschitz (1/L_Sigma), diameter "
        f"(Theorem 2 bound), adaptive (1/L_hat each iteration) {default('step_size')}",
    )
    g.add_argument("--eta", type=float, help=f"step size for --step-size fixed {default('eta')}")
    g.add_argument(
        "--tolerance", type=float, metavar="TOL", help=f"stop when ||grad F||_P <= TOL, 0 never stops early {default('tolerance')}"
    )
    g.add_argument("--seed", type=int, help=f"PRNG seed {default('seed')}")
    g.add_argument(
        "--no-antithetic",
        dest="antithetic",
        action="store_const",
        const=False,
        help="plain instead of antithetic (mu +- eps) sampling (default: antithetic)",
    )
    g.add_argument(
        "--shard-samples",
        dest="shard_samples",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="split the samples across all visible devices (JAX NamedSharding); N must divide evenly "
        "(default: on when JAX runs on a CPU with several cores, where mjx-mppi makes one XLA device per "
        "core (see MJX_MPPI_CPU_DEVICES) and N divides evenly; off elsewhere)",
    )


def _mpc_options(parser: argparse.ArgumentParser) -> None:
    d = _defaults(MpcConfig)

    def default(name: str) -> str:
        return f"(default: the task file's [mpc] {name}, else {d[name]})"

    g = parser.add_argument_group("closed loop")
    g.add_argument("--max-steps", type=int, metavar="S", help=f"most MPC steps {default('max_steps')}")
    g.add_argument(
        "--goal-tolerance",
        type=float,
        metavar="D",
        help=f"goal reached when the goal coordinates are within D of the target {default('goal_tolerance')}",
    )
    g.add_argument(
        "--plant",
        choices=("mujoco", "mjx"),
        help="the system controlled: C MuJoCo on the same MJCF, or MJX (the whole episode is then one "
        f"compiled program, and recordings hold the MPC steps but not the per-iteration samples) {default('plant')}",
    )


def _output_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("output")
    g.add_argument("--record", metavar="PATH", help="write a Rerun recording (.rrd) here as the run goes (default: none)")
    g.add_argument(
        "--max-logged-samples",
        type=int,
        default=64,
        metavar="M",
        help="sampled trajectories logged per iteration: the top-weighted half plus a random subset (default: 64)",
    )
    g.add_argument("--json", metavar="PATH", help="write the summary as JSON here (default: none)")
    g.add_argument("--quiet", action="store_true", help="no progress bar (default: show it)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mjx-mppi",
        description="Sampling-based trajectory planning on MuJoCo scenes: MPPI as preconditioned "
        "gradient descent on the free energy, rolled out with MJX.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    plan = sub.add_parser(
        "plan",
        help="optimise one open-loop control sequence",
        description="Optimise an open-loop control sequence for TASK and print a summary.",
    )
    plan.add_argument("task", metavar="TASK", help="a task file (.toml) or a bundled task name (see `mjx-mppi tasks`)")
    _planner_options(plan)
    _output_options(plan)
    mpc = sub.add_parser(
        "mpc",
        help="run a receding-horizon closed-loop episode",
        description="Plan with K inner iterations, apply the first control to the plant, warm-start, repeat "
        "until the goal is reached, a step limit, or no feasible plan.",
    )
    mpc.add_argument("task", metavar="TASK", help="a task file (.toml) or a bundled task name (see `mjx-mppi tasks`)")
    _planner_options(mpc)
    _mpc_options(mpc)
    _output_options(mpc)
    sub.add_parser("tasks", help="list the bundled tasks")
    return parser


def _enable_compilation_cache() -> None:
    """JAX's persistent compilation cache for this process (never set at import)."""
    import jax

    location = os.environ.get("MJX_MPPI_COMPILATION_CACHE", str(Path.home() / ".cache" / "mjx_mppi" / "jax"))
    if location.lower() == "off":
        return
    jax.config.update("jax_compilation_cache_dir", location)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _progress(total: int, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="it", disable=quiet, file=sys.stderr, dynamic_ncols=True)


def _setup(args: argparse.Namespace):
    """Validate every input (paths, task, hyperparameters) and build the planner and recorder."""
    import dataclasses

    from mjx_mppi.planner import Planner
    from mjx_mppi.task_file import load_task

    record_path = _check_output_path(args.record, "--record")
    json_path = _check_output_path(args.json, "--json")
    if args.max_logged_samples < 0:
        raise CliError(f"--max-logged-samples must be >= 0, got {args.max_logged_samples}")
    task = load_task(args.task)
    overrides = {
        k: getattr(args, k)
        for k in (
            "num_samples", "iterations", "temperature", "sigma", "step_size", "eta", "tolerance", "seed", "antithetic",
            "shard_samples",
        )
    }
    config = PlannerConfig.for_task(task, **{**overrides, "shard_samples": bool(overrides["shard_samples"])})
    if overrides["shard_samples"] is None and devices.shard_by_default(config.num_samples):
        config = dataclasses.replace(config, shard_samples=True)
    mpc_config = None
    if args.command == "mpc":
        mpc_config = MpcConfig.for_task(
            task, max_steps=args.max_steps, goal_tolerance=args.goal_tolerance, plant=args.plant
        )
    if record_path is not None and not (mpc_config is not None and mpc_config.plant == "mjx"):
        config = dataclasses.replace(config, logged_samples=min(args.max_logged_samples, config.num_samples))
    planner = Planner(task, config)
    recorder = None
    if record_path is not None:
        import mujoco

        from mjx_mppi.record import Recorder

        data = mujoco.MjData(task.mj_model)
        data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
        recorder = Recorder(
            record_path,
            task.mj_model,
            data,
            max_logged_samples=config.logged_samples,
            mpc_metrics=MPC_METRICS if mpc_config is not None else (),
        )
    return task, planner, mpc_config, recorder, json_path


MPC_METRICS = ("plan_cost", "acceptance", "solve_time", "clearance")


def _write_json(path: Path | None, summary: dict) -> None:
    if path is not None:
        path.write_text(json.dumps(summary, indent=2))


def run_mpc_command(args: argparse.Namespace) -> dict:
    """Validate everything, then run one closed-loop episode; returns the summary dict."""
    from mjx_mppi.mpc import run_mpc

    task, planner, mpc_config, recorder, json_path = _setup(args)
    try:
        with _progress(mpc_config.max_steps, args.quiet) as bar:

            def on_step(step, result, info):
                if recorder is not None:
                    logged = result.diagnostics if planner.config.logged_samples else None
                    recorder.log_iterations(result.diagnostics, logged, mpc_step=step)
                    metrics = {k: info[k] for k in MPC_METRICS}
                    recorder.log_mpc_step(step, info["body_pos"], result.body_pos, metrics)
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
                    recorder.log_mpc_step(step, episode.body_pos[: step + 2], episode.plan_body_pos[step], metrics)
                bar.update(episode.steps)
    finally:
        if recorder is not None:
            recorder.close()
    summary = {"task": task.name, "plant": mpc_config.plant, "iterations_per_step": planner.config.iterations}
    summary.update(_device_fields(planner))
    summary.update(episode.metrics())
    summary["executed_qpos"] = episode.qpos.tolist()
    if recorder is not None:
        summary["recording"] = str(args.record)
    _write_json(json_path, summary)
    return summary


def run_plan(args: argparse.Namespace) -> dict:
    """Validate everything, then plan; returns the summary dict."""
    task, planner, _, recorder, json_path = _setup(args)
    config = planner.config
    t0 = time.perf_counter()
    state = planner.init()
    chunks = []
    interrupted = False
    try:
        with _progress(config.iterations, args.quiet) as bar:
            for state, diagnostics in planner.run_chunks(state):
                chunks.append(diagnostics)
                if recorder is not None:
                    recorder.log_iterations(diagnostics, diagnostics if config.logged_samples else None)
                bar.update(len(diagnostics.free_energy))
                bar.set_postfix(cost=f"{float(diagnostics.mean_cost[-1]):.4g}")
    except KeyboardInterrupt:
        # Ctrl-C: keep what ran; the recording is closed (footer written) below.
        interrupted = True
    finally:
        if recorder is not None:
            recorder.close()
    if not chunks:
        raise KeyboardInterrupt
    diagnostics = type(chunks[0])(*(np.concatenate(field) for field in zip(*chunks)))
    result = planner.result(planner.summarize(state, diagnostics, len(diagnostics.free_energy)), state)
    elapsed = time.perf_counter() - t0

    summary = {
        "task": task.name,
        "final_cost": result.cost,
        "feasible": result.feasible,
        "plan_source": result.source,
        "iterations": result.iterations,
        "converged": result.converged,
        "mean_acceptance": float(np.mean(result.diagnostics.acceptance)),
        "final_grad_norm": float(result.diagnostics.grad_norm[-1]),
        "step_size_policy": config.step_size,
        "step_size": float(result.diagnostics.step_size[-1]),
        "lipschitz": planner.lipschitz,
        "wall_time_s": elapsed,
        "interrupted": interrupted,
        "controls": result.controls.tolist(),
        **_device_fields(planner),
    }
    summary.update(_qp_gap(task, result.cost))
    if recorder is not None:
        summary["recording"] = str(args.record)
    _write_json(json_path, summary)
    return summary


def _device_fields(planner) -> dict:
    import jax

    return {"backend": jax.default_backend(), "devices": jax.device_count(), "shard_samples": planner.config.shard_samples}


def _qp_gap(task, cost: float) -> dict:
    """Gap to the exact QP optimum where the task is a linear-quadratic one."""
    from mjx_mppi.baselines import lqr_qp, solve_qp
    from mjx_mppi.errors import TaskError

    if task.obstacles is not None or task.custom_cost is not None:
        return {}
    try:
        _, f_star = solve_qp(lqr_qp(task))
    except TaskError:
        return {}
    return {"qp_optimum": f_star, "optimality_gap": cost - f_star}


def _print_summary(summary: dict) -> None:
    lines = [
        f"task            {summary['task']}",
        f"final cost      {summary['final_cost']:.6g}  ({'feasible' if summary['feasible'] else 'INFEASIBLE'}, "
        f"from the {summary['plan_source'].replace('_', ' ')})",
    ]
    if "optimality_gap" in summary:
        lines.append(f"QP optimum      {summary['qp_optimum']:.6g}  (gap {summary['optimality_gap']:.3g})")
    lines += [
        f"iterations      {summary['iterations']}{'  (converged)' if summary['converged'] else ''}"
        + ("  (interrupted)" if summary["interrupted"] else ""),
        f"acceptance      {100 * summary['mean_acceptance']:.1f}% mean over iterations",
        f"step size       {summary['step_size']:.4g} ({summary['step_size_policy']}"
        + (f", L = {summary['lipschitz']:.4g})" if summary["lipschitz"] is not None else ")"),
        f"wall time       {summary['wall_time_s']:.2f} s (compilation included)",
    ]
    if "recording" in summary:
        lines.append(f"recording       {summary['recording']}")
    print("\n".join(lines))


def _print_mpc_summary(summary: dict) -> None:
    lines = [
        f"task            {summary['task']} (plant: {summary['plant']}, K = {summary['iterations_per_step']})",
        f"outcome         {'success' if summary['success'] else 'FAILED'}: {summary['reason']}",
        f"steps           {summary['steps']}",
        f"collisions      {summary['collisions']} (min clearance {summary['min_clearance']:.3g})",
        f"acceptance      {100 * summary['mean_acceptance']:.1f}% mean",
        f"plan cost       {summary['average_plan_cost']:.6g} average over steps",
        f"executed cost   {summary['executed_cost']:.6g}",
        f"wall time       {summary['wall_time_s']:.2f} s ({1e3 * summary['time_per_step_s']:.1f} ms per step; "
        f"compilation {summary['compile_time_s']:.1f} s excluded)",
    ]
    if "recording" in summary:
        lines.append(f"recording       {summary['recording']}")
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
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
            _print_mpc_summary(summary)
            interrupted = summary["reason"].startswith("interrupted")
        else:
            summary = run_plan(args)
            _print_summary(summary)
            interrupted = summary["interrupted"]
        return EXIT_INTERRUPTED if interrupted else 0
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
