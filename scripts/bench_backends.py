"""MJX's two backends side by side on one device: MJX-JAX, MJX-Warp in each graph mode, the floor.

    python scripts/bench_backends.py --out docs/bench_backends               # every section (issue
    17)
    python scripts/bench_backends.py --quick --out /tmp/bench_backends       # CPU smoke test, tiny
    sizes
    python scripts/bench_backends.py --out DIR --sections planner,mpc        # a part of it
    python scripts/bench_backends.py --table DIR                             # print the tables of
    DIR

On a GPU the whole run is about 100 compiled programs (MJX-JAX ~5 s each) plus Warp's kernel
build on a cold cache, so in 10-minute device calls run it as three calls on one warm
machine, ``--sections rollouts``, ``--sections planner``, ``--sections mpc`` (add
``--variants`` to drop a graph mode that fails), each into the call's output folder, then
``--table`` over the three files together. (On the 2-core CPU, MJX-JAX hangs on the 6-object
push scene from N = 32, idle, in ``block_until_ready``; ``--quick`` uses 2 objects. A call that
hangs there keeps its rows: rerun the rest with ``--tasks push --variants warp/...``.)

Sections, each in DIR/<section>.json, rewritten after every row (a run cut short keeps what it
measured; a later run into the same DIR adds the other sections):

- ``rollouts``: the scored rollout ``controls (N, T, nu) -> (cost, feasible)`` (what the planner
  reads) of the Dubins car, the double integrator and a contact-rich push scene
  (``benchmarks.contact_scene``, 6 objects; ``--tasks`` picks) at each N, for every variant
  and the hand-written JAX floor (``benchmarks/jax_floor.py``, the two bundled models only);
  with each Warp variant's agreement with MJX-JAX (feasibility, cost) at the smallest N.
- ``planner``: one planner iteration (chained) and one K = 10 plan (the K-loop in one program)
  of the Dubins car at N = 1024 and 16384.
- ``mpc``: the closed-loop MPC step on the MJX plant (the whole episode one program): Dubins,
  N = 1024, K = 1 and 10, its wall time per step after a compiled first episode.

Variants: ``jax`` (MJX's JAX step, the default backend) and ``warp/<mode>`` for each Warp graph
mode (``mjx_mppi.core._config.GRAPH_MODES``); a mode that fails is recorded with its error and
skipped
for that task's larger sizes. The device is ``jax.devices()[0].device_kind``. Warp compiles
its kernels once per machine (``WARP_CACHE_PATH``, default ~/.cache/warp): keep that cache
between calls on one machine. Imports neither rerun-sdk nor cvxpy.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402

from benchmarks.baselines import load_floor, sample_controls, scored_rollout  # noqa: E402
from benchmarks.config import BenchConfig  # noqa: E402
from benchmarks.contact_scene import push_task  # noqa: E402
from benchmarks.machine import machine_info  # noqa: E402
from benchmarks.planning import make_planner, time_plan, time_update  # noqa: E402
from benchmarks.rollouts import compare, time_jitted  # noqa: E402
from benchmarks.timing import error_text, failure  # noqa: E402
from mjx_mppi import MpcConfig, load_settings, load_task, run_mpc  # noqa: E402
from mjx_mppi.sim import make_rollout
from mjx_mppi.tasks._backend import (
    GRAPH_MODES,  # noqa: E402
    quiet_warp,  # noqa: E402
)

SECTIONS = ("rollouts", "planner", "mpc")
# jax first (the reference), then Warp's graph modes, WARP (MJX's GPU default) first and JAX
# capture last: MJX's own tests call that one incompatible with MuJoCo Warp on a GPU, and a
# failure that takes the CUDA context with it should cost only the rows after it.
WARP_ORDER = sorted(GRAPH_MODES, key=lambda mode: (mode == "jax", mode != "warp"))
VARIANTS = {"jax": ("jax", None), **{f"warp/{mode}": ("warp", mode) for mode in WARP_ORDER}}
ROLLOUT_TASKS = ("dubins_car", "double_integrator", "push")
ENVIRONMENT = (
    "XLA_FLAGS",
    "XLA_PYTHON_CLIENT_PREALLOCATE",
    "XLA_PYTHON_CLIENT_MEM_FRACTION",
    "WARP_CACHE_PATH",
)


@dataclasses.dataclass(frozen=True)
class Plan:
    """What one run measures (``--quick``: tiny sizes, every code path)."""

    rollout_sizes: tuple[int, ...] = (1024, 16384, 131072)
    planner_sizes: tuple[int, ...] = (1024, 16384)
    iterations: int = 10
    mpc_samples: int = 1024
    mpc_iterations: tuple[int, ...] = (1, 10)
    mpc_max_steps: int | None = None  # None: the task file's
    contact_objects: int = 6
    tasks: tuple[str, ...] = ROLLOUT_TASKS

    @classmethod
    def quick(cls) -> Plan:
        return cls(
            rollout_sizes=(16, 32),
            planner_sizes=(16,),
            iterations=2,
            mpc_samples=16,
            mpc_iterations=(1, 2),
            mpc_max_steps=3,
            contact_objects=2,
        )


def rollout_tasks(plan: Plan) -> dict:
    """The tasks of the rollouts section (``plan.tasks`` of ``ROLLOUT_TASKS``), by task name."""
    make = {
        "dubins_car": lambda: load_task("dubins_car"),
        "double_integrator": lambda: load_task("double_integrator"),
        "push": lambda: push_task(plan.contact_objects),
    }
    tasks = [make[name]() for name in plan.tasks]
    return {task.name: task for task in tasks}


def bench_task_rollouts(task, sizes, variants, floor, timing, log, out: dict, save) -> None:
    """Fill ``out`` with ``{method: [row per N]}`` (each variant, and the floor for the bundled
    models) and ``agreement`` (each Warp variant against jax at the smallest N), saving after
    every row; a method stops at its first failure or a call over the time budget."""
    builds = {
        name: (
            lambda b=VARIANTS[name]: scored_rollout(
                make_rollout(task, b[0], graph_mode=b[1]).batched, task
            )
        )
        for name in variants
    }
    if floor is not None and task.name in ("dubins_car", "double_integrator"):
        builds["floor"] = lambda: scored_rollout(floor.make_floor(task), task)
    out.update(horizon=task.horizon, agreement={}, stopped={})
    controls = {n: sample_controls(task, n) for n in sizes}
    reference = None  # (cost, feasible) of jax at the smallest N
    for name, build in builds.items():  # variant by variant: a crash loses only the rows after it
        out[name] = []
        for n in sizes:
            try:
                row, compiled = time_jitted(build(), controls[n], task.horizon, timing)
            except Exception as exc:  # noqa: BLE001 - record it, go on with the other methods
                out["stopped"][name] = failure(exc)
                out[name].append({"N": n, "error": out["stopped"][name]})
                log(f"  {task.name:18s} {name:20s} N={n:7d} failed: {out['stopped'][name][:120]}")
                break
            out[name].append(row)
            log(
                f"  {task.name:18s} {name:20s} N={n:7d} {row['median_s'] * 1e3:10.3f} ms (compile "
                f"{row['compile_s']:.1f} s)"
            )
            if n == sizes[0] and name != "floor":
                result = tuple(jax.device_get(x) for x in compiled(controls[n]))
                reference = result if name == "jax" else reference
                if name != "jax" and reference is not None:
                    out["agreement"][name] = compare(*reference, *result)
            save()
            if row["median_s"] > timing.max_call_s:
                out["stopped"][name] = f"time budget: {row['median_s']:.2f} s per call at N={n}"
                break


def bench_rollouts(plan: Plan, variants, floor, timing, log, out: dict, save) -> None:
    """The rollouts section: every task of ``rollout_tasks``, into ``out[task name]``."""
    for name, task in rollout_tasks(plan).items():
        try:
            bench_task_rollouts(
                task,
                plan.rollout_sizes,
                variants,
                floor,
                timing,
                log,
                out.setdefault(name, {}),
                save,
            )
        except Exception as exc:  # noqa: BLE001 - one task's failure keeps the others
            out[name] = {"error": error_text(exc)}


def measure_variants(task, variants, sizes, measure, describe, log, out: list, save) -> None:
    """For each variant and (N, K) of ``sizes``: a planner of the task, ``measure(planner) ->
    dict`` merged into its row (appended to ``out``, then saved; ``describe(row)`` its progress
    line). A variant's first failure is its last row."""
    for name in variants:
        backend, mode = VARIANTS[name]
        for n, k in sizes:
            row = {"variant": name, "N": n, "K": k, "horizon": task.horizon}
            out.append(row)
            try:
                row.update(measure(make_planner(task, n, k, backend=backend, graph_mode=mode)))
            except Exception as exc:  # noqa: BLE001 - record it, go on with the other variants
                row["error"] = failure(exc)
            save()
            log(
                f"  {name:20s} N={n:6d} K={k:3d} "
                + (f"failed: {row['error'][:120]}" if "error" in row else describe(row))
            )
            if "error" in row:
                break


def bench_planner(plan: Plan, variants, timing, log, out: list, save) -> None:
    """One iteration and one K-plan of the Dubins car for each variant and N, appended to
    ``out``."""
    measure_variants(
        load_task("dubins_car"),
        variants,
        [(n, plan.iterations) for n in plan.planner_sizes],
        lambda planner: {
            "iteration": time_update(planner, timing),
            "plan": time_plan(planner, timing),
        },
        lambda row: (
            f"iteration {row['iteration']['median_s'] * 1e3:8.3f} ms, plan "
            f"{row['plan']['median_s'] * 1e3:8.3f} ms"
        ),
        log,
        out,
        save,
    )


def episode(planner, config: MpcConfig, seed: int) -> dict:
    """One MJX-plant episode's numbers."""
    result = run_mpc(planner, config, seed=seed)
    return {
        "seed": seed,
        "steps": result.steps,
        "success": bool(result.success),
        "wall_time_s": result.wall_time,
        "compile_time_s": result.compile_time,
        "time_per_step_s": result.wall_time / max(result.steps, 1),
    }


def bench_mpc(plan: Plan, variants, log, out: list, save) -> None:
    """The MJX-plant MPC step of the Dubins car (N = ``plan.mpc_samples``) for each variant and
    K, appended to ``out``: a first episode (compiles, seed 0), then a timed one (seed 1)."""
    task = load_task("dubins_car")
    config = load_settings(task.source, plant="mjx", max_steps=plan.mpc_max_steps).mpc
    measure_variants(
        task,
        variants,
        [(plan.mpc_samples, k) for k in plan.mpc_iterations],
        lambda planner: {
            "first": episode(planner, config, 0),
            "timed": episode(planner, config, 1),
        },
        lambda row: (
            f"{row['timed']['time_per_step_s'] * 1e3:8.3f} ms per MPC step "
            f"({row['timed']['steps']} steps, "
            f"compile {row['first']['compile_time_s']:.1f} s)"
        ),
        log,
        out,
        save,
    )


def ms(row: dict | None) -> str:
    """A row's time in ms for a table cell ("-" where missing, "failed" for an error)."""
    if row is None:
        return "-"
    if "error" in row:
        return "failed"
    return f"{row['median_s'] * 1e3:.3f}"


def ratio(row: dict | None, base: dict | None) -> str:
    """``row``'s time over ``base``'s as "12.3x" ("-" where either is missing)."""
    if not row or not base or "median_s" not in row or "median_s" not in base:
        return "-"
    return f"{row['median_s'] / base['median_s']:.3g}x"


def rollout_table(section: dict) -> list[str]:
    """Markdown rows: ms per scored rollout for each task, N and method; warp over jax and the
    best over the floor; then each Warp variant's agreement with JAX."""
    lines = []
    for task, data in section.items():
        if "error" in data:
            lines.append(f"{task}: failed: {data['error']}")
            continue
        methods = [m for m in ("floor", *VARIANTS) if m in data]
        by_n = {m: {r["N"]: r for r in data[m]} for m in methods}
        sizes = sorted({n for rows in by_n.values() for n in rows})
        lines += [
            f"\nRollouts, {task} (T = {data['horizon']}), ms per call of N rollouts:\n",
            "| N | "
            + " | ".join(methods)
            + " | jax / floor | best warp / floor | jax / best warp |",
            "|---" * (len(methods) + 4) + "|",
        ]
        for n in sizes:
            warps = [
                by_n[m].get(n)
                for m in methods
                if m.startswith("warp") and "median_s" in by_n[m].get(n, {})
            ]
            best = min(warps, key=lambda r: r["median_s"], default=None)
            jax_row, floor_row = by_n.get("jax", {}).get(n), by_n.get("floor", {}).get(n)
            cells = [ms(by_n[m].get(n)) for m in methods] + [
                ratio(jax_row, floor_row),
                ratio(best, floor_row),
                ratio(jax_row, best),
            ]
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
        for name, agreement in data.get("agreement", {}).items():
            worst = agreement["max_relative_cost_difference"]
            lines.append(
                f"\n{name} against jax at N = {data['jax'][0]['N']}: feasibility agreement "
                f"{agreement['feasibility_agreement']:.4f}, largest relative cost difference "
                f"{'-' if worst is None else f'{worst:.2g}'}"
            )
    return lines


def variant_table(title: str, columns: tuple[str, ...], rows: list[dict], cells) -> list[str]:
    """Markdown rows of per-variant results: ``cells(row)`` for a measured row; variant, N, K
    and "failed" for a row with an error."""
    lines = [f"\n{title}\n", "| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    for r in rows:
        values = (
            [r["variant"], str(r["N"]), str(r["K"])] + ["failed"] * (len(columns) - 3)
            if "error" in r
            else cells(r)
        )
        lines.append("| " + " | ".join(values) + " |")
    return lines


def planner_table(rows: list[dict]) -> list[str]:
    """Markdown rows: one iteration and one K-plan per variant and N."""
    return variant_table(
        "Planner, dubins_car (T = 20): one iteration (chained) and one K-iteration plan:",
        ("variant", "N", "K", "iteration ms", "plan ms", "plans per s"),
        rows,
        lambda r: [
            r["variant"],
            str(r["N"]),
            str(r["K"]),
            ms(r["iteration"]),
            ms(r["plan"]),
            f"{1 / r['plan']['median_s']:.1f}",
        ],
    )


def mpc_table(rows: list[dict]) -> list[str]:
    """Markdown rows: the MJX-plant MPC step per variant and K."""
    return variant_table(
        "Closed loop, dubins_car on the MJX plant (one program per episode):",
        ("variant", "N", "K", "ms per step", "steps per s", "steps", "first compile s"),
        rows,
        lambda r: [
            r["variant"],
            str(r["N"]),
            str(r["K"]),
            f"{r['timed']['time_per_step_s'] * 1e3:.3f}",
            f"{1 / r['timed']['time_per_step_s']:.1f}",
            str(r["timed"]["steps"]),
            f"{r['first']['compile_time_s']:.1f}",
        ],
    )


def table(out: Path) -> str:
    """The markdown tables of every section file in ``out``, each headed by its device."""
    lines = []
    render = {"rollouts": rollout_table, "planner": planner_table, "mpc": mpc_table}
    for section in SECTIONS:
        path = out / f"{section}.json"
        if not path.is_file():
            continue
        result = json.loads(path.read_text())
        machine = result["machine"]
        lines.append(
            f"\n### {section}: {machine['device']} ({machine['backend']}), {machine['date']}"
        )
        data = result[section]
        lines += (
            [f"failed: {data['error']}"]
            if isinstance(data, dict) and "error" in data
            else render[section](data)
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The command line (module docstring)."""
    p = argparse.ArgumentParser(
        prog="scripts/bench_backends.py", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--out", metavar="DIR", help="write DIR/<section>.json (created if missing)")
    p.add_argument(
        "--table", metavar="DIR", help="print the tables of an earlier run's DIR; run nothing"
    )
    p.add_argument(
        "--quick", action="store_true", help="tiny sizes (a CPU smoke test of every code path)"
    )
    p.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)}",
    )
    p.add_argument(
        "--variants",
        default=",".join(VARIANTS),
        help=f"comma-separated subset of {','.join(VARIANTS)}",
    )
    p.add_argument("--sizes", help="rollout sizes N, comma-separated (default 1024,16384,131072)")
    p.add_argument(
        "--tasks",
        help=f"tasks of the rollouts section, comma-separated subset of {','.join(ROLLOUT_TASKS)}",
    )
    p.add_argument(
        "--floor", metavar="PATH", help="the floor module (default: benchmarks/jax_floor.py)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def run_sections(args, plan: Plan, out: Path, log) -> None:
    """Measure each requested section into ``out/<section>.json``, rewritten after every row."""
    variants = tuple(args.variants.split(","))
    timing = BenchConfig.for_backend(
        jax.default_backend(), quick=args.quick
    )  # repeats and the time budget
    floor = load_floor(args.floor)
    steps = {
        "rollouts": (
            dict,
            lambda data, save: bench_rollouts(plan, variants, floor, timing, log, data, save),
        ),
        "planner": (
            list,
            lambda data, save: bench_planner(plan, variants, timing, log, data, save),
        ),
        "mpc": (list, lambda data, save: bench_mpc(plan, variants, log, data, save)),
    }
    environment = {k: os.environ.get(k) for k in ENVIRONMENT}
    for section in args.sections.split(","):
        log(f"[{section}]")
        make, measure = steps[section]
        result = {
            "machine": machine_info(),
            "environment": environment,
            "plan": dataclasses.asdict(plan),
            "variants": variants,
            section: make(),
        }
        t0 = time.perf_counter()

        def save():
            result["seconds"] = time.perf_counter() - t0
            (out / f"{section}.json").write_text(json.dumps(result, indent=1, default=float))

        try:
            measure(result[section], save)
        except Exception as exc:  # noqa: BLE001 - a failed section keeps the others
            result[section] = {"error": error_text(exc)}
        save()


def main(argv: list[str] | None = None) -> int:
    """``python scripts/bench_backends.py ARGS``; exit status 2 for bad arguments."""
    args = build_parser().parse_args(argv)
    if args.table:
        print(table(Path(args.table)))
        return 0
    unknown = (
        set(args.sections.split(",")) - set(SECTIONS)
        | set(args.variants.split(",")) - set(VARIANTS)
        | set((args.tasks or "").split(",")) - set(ROLLOUT_TASKS) - {""}
    )
    if not args.out or unknown:
        print(
            "scripts/bench_backends.py: error: "
            f"{'--out DIR is required' if not args.out else f'unknown {sorted(unknown)}'}",
            file=sys.stderr,
        )
        return 2
    quiet_warp()
    plan = Plan.quick() if args.quick else Plan()
    if args.sizes:
        plan = dataclasses.replace(plan, rollout_sizes=tuple(int(n) for n in args.sizes.split(",")))
    if args.tasks:
        plan = dataclasses.replace(plan, tasks=tuple(args.tasks.split(",")))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    log(f"device {jax.devices()[0].device_kind} ({jax.default_backend()})")
    run_sections(args, plan, out, log)
    print(table(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
