"""Benchmarks: rollout throughput, planner latency and closed-loop MPC time, with baselines.

``main(argv)`` is the command line of ``python scripts/bench.py``; ``run(config)`` measures
the configured sections on the default JAX device of this process, each figure the median of
repeated calls after a warm-up call (compilation timed separately), and writes one JSON file
after each section. ``--markdown`` writes the tables into a marked block of
docs/BENCHMARKS.md and ``--plot`` the log-log scaling figure (matplotlib, imported only then).
XLA_FLAGS are read from the environment as usual; the benchmark sets them only for the child
processes of the XLA_FLAGS variants.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from mjx_mppi import load_task

from .against import run_against
from .baselines import FLOOR_PATH, load_floor
from .children import bench_cache, bench_xla_flags
from .closed_loop import bench_mpc
from .config import SECTIONS, XLA_FLAG_VARIANTS, BenchConfig
from .levers import LEVERS, bench_levers
from .machine import machine_info
from .planning import bench_planner, bench_scaling
from .rollouts import bench_rollouts
from .solver import SCENES as SOLVER_SCENES
from .solver import bench_solver
from .stages import bench_profile
from .tables import markdown, write_markdown_block
from .targets import targets
from .timing import error_text


def guarded(fn, *args):
    """``fn(*args)``, or ``{"error": ...}`` if it raises (one task's failure keeps the others)."""
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001
        return {"error": error_text(exc)}


def section_steps(
    config: BenchConfig, floor, results: dict, save, log
) -> list[tuple[str, Callable[[], Any]]]:
    """(section name, the call that measures it), in the order a run goes through them."""
    tasks = {name: load_task(name) for name in config.tasks}
    dubins = load_task("dubins_car")
    planner_rows = lambda: results.get("planner", {}).get("dubins_car") or []  # noqa: E731
    on_row = lambda rows: (results.__setitem__("xla_flags", rows), save())  # noqa: E731
    return [
        (
            "rollouts",
            lambda: {
                name: guarded(bench_rollouts, task, config, floor, log)
                for name, task in tasks.items()
            },
        ),
        (
            "planner",
            lambda: {
                name: guarded(bench_planner, task, config, log) for name, task in tasks.items()
            },
        ),
        ("mpc", lambda: bench_mpc(dubins, config, log)),
        ("scaling", lambda: bench_scaling(dubins, config, planner_rows(), log)),
        ("levers", lambda: bench_levers(dubins, config, log)),
        (
            "solver",
            lambda: bench_solver(
                config, log, on_scene=lambda out: (results.__setitem__("solver", out), save())
            ),
        ),
        ("profile", lambda: bench_profile(dubins, config, floor, log)),
        ("xla_flags", lambda: bench_xla_flags(config, log, on_row=on_row)),
        ("cache", lambda: bench_cache(log)),
    ]


def wanted(name: str, config: BenchConfig) -> bool:
    """Whether a run of ``config`` measures section ``name`` (xla_flags rides on levers)."""
    return name in config.sections or (
        name == "xla_flags" and "levers" in config.sections and bool(config.xla_flag_variants)
    )


def run(config: BenchConfig, *, floor=None, json_path: Path | None = None, log=print) -> dict:
    """Run the configured sections; results are written to ``json_path`` after each one."""
    results: dict[str, Any] = {"machine": machine_info(), "config": dataclasses.asdict(config)}
    if floor is None:
        results["floor"] = "scripts/benchmarks/jax_floor.py not found: floor baselines skipped"

    def save():
        """Evaluate the targets and write the results so far to ``json_path``."""
        results["targets"] = targets(results)
        if json_path is not None:
            json_path.write_text(json.dumps(results, indent=1, default=float))

    log(
        f"device {results['machine']['device']} ({results['machine']['backend']}), host "
        f"{results['machine']['cpu']}"
    )
    for name, step in section_steps(config, floor, results, save, log):
        if not wanted(name, config):
            continue
        log(f"[{name}]")
        t0 = time.perf_counter()
        try:
            results[name] = step()
        except Exception as exc:  # noqa: BLE001 - a failed section must not lose the others
            results[name] = {"error": error_text(exc)}
            log(f"  failed: {results[name]['error']}")
        results.setdefault("section_seconds", {})[name] = time.perf_counter() - t0
        save()
    return results


def ints(text: str) -> tuple[int, ...]:
    """``"256,1024"`` -> ``(256, 1024)``."""
    return tuple(int(x) for x in text.split(",") if x)


def build_parser() -> argparse.ArgumentParser:
    """The options of ``python scripts/bench.py`` (those of the former ``mjx-mppi bench``)."""
    p = argparse.ArgumentParser(prog="scripts/bench.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", metavar="PATH", help="write the results here (JSON)")
    p.add_argument(
        "--markdown", metavar="PATH", help="write the tables into this markdown file's bench block"
    )
    p.add_argument("--label", help="markdown block label (default: cpu or gpu)")
    p.add_argument("--plot", metavar="PATH", help="write the log-log scaling figure (PNG) here")
    p.add_argument(
        "--from-json",
        metavar="PATH",
        nargs="+",
        help="render --markdown/--plot from earlier results; run nothing",
    )
    p.add_argument(
        "--quick", action="store_true", help="tiny sizes: checks the benchmark runs (smoke test)"
    )
    p.add_argument("--sections", help=f"comma-separated subset of {','.join(SECTIONS)}")
    p.add_argument(
        "--tasks", help="comma-separated bundled tasks of the rollouts and planner sections"
    )
    p.add_argument("--sizes", type=ints, help="rollout batch sizes N, comma-separated")
    p.add_argument("--planner-sizes", type=ints, help="planner N, comma-separated")
    p.add_argument("--iterations", type=int, help="K of the timed plan")
    p.add_argument("--levers", help=f"comma-separated subset of {','.join(LEVERS)}")
    p.add_argument(
        "--solver-scenes", help=f"comma-separated subset of {','.join(SOLVER_SCENES)} (solver)"
    )
    p.add_argument("--lever-rollout-size", type=int, help="rollout N of the levers table")
    p.add_argument("--no-xla-flags", action="store_true", help="skip the XLA_FLAGS child processes")
    p.add_argument(
        "--xla-flag-variants",
        help=f"comma-separated subset of the XLA_FLAGS variants: {' | '.join(XLA_FLAG_VARIANTS)}",
    )
    p.add_argument(
        "--floor",
        metavar="PATH",
        help=f"the floor module (default: {FLOOR_PATH.parent.name}/{FLOOR_PATH.name} beside the "
        "bench)",
    )
    p.add_argument(
        "--against",
        metavar="REF",
        help="also run the same benchmark on git commit REF (e.g. HEAD~1) and compare every "
        "timed figure with it (benchmarks/against.py)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def split(text: str | None) -> tuple[str, ...] | None:
    """``"a,b"`` -> ``("a", "b")``; None stays None (keep the default)."""
    return tuple(text.split(",")) if text else None


def config_from_args(args: argparse.Namespace) -> BenchConfig:
    """The backend's ``BenchConfig`` with the command line's overrides."""
    config = BenchConfig.for_backend(jax.default_backend(), quick=args.quick)
    overrides = {
        "sections": split(args.sections),
        "tasks": split(args.tasks),
        "sizes": args.sizes,
        "planner_sizes": args.planner_sizes,
        "iterations": args.iterations,
        "levers": split(args.levers),
        "solver_scenes": split(args.solver_scenes),
        "lever_rollout_size": args.lever_rollout_size,
        "xla_flag_variants": () if args.no_xla_flags else split(args.xla_flag_variants),
    }
    return dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})


def main(argv: list[str] | None = None, *, floor=None) -> int:
    """``python scripts/bench.py ARGS``; returns the exit status (2 for an unknown section or
    lever). ``floor``: the floor module, if the caller has it loaded."""
    args = build_parser().parse_args(argv)
    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    if args.from_json:
        runs = [json.loads(Path(p).read_text()) for p in args.from_json]
    else:
        config = config_from_args(args)
        unknown = (
            set(config.sections) - set(SECTIONS)
            | set(config.levers) - set(LEVERS)
            | set(config.xla_flag_variants) - set(XLA_FLAG_VARIANTS)
            | set(config.solver_scenes) - set(SOLVER_SCENES)
        )
        if unknown:
            print(
                "scripts/bench.py: error: unknown section, lever, XLA_FLAGS variant or scene "
                f"{sorted(unknown)}",
                file=sys.stderr,
            )
            return 2
        floor = floor if floor is not None else load_floor(args.floor)
        json_path = Path(args.json) if args.json else None
        runs = [run(config, floor=floor, json_path=json_path, log=log)]
        if args.against:
            runs[0]["against"] = run_against(args.against, list(argv or sys.argv[1:]), log)
            if json_path is not None:
                json_path.write_text(json.dumps(runs[0], indent=1, default=float))
        if not args.quiet:
            print(markdown(runs[0]))
    if args.markdown:
        for results in runs:
            write_markdown_block(
                Path(args.markdown), args.label or results["machine"]["backend"], markdown(results)
            )
    if args.plot:
        from .figure import plot_scaling

        plot_scaling(runs, Path(args.plot))
    return 0
