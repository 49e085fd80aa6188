"""One run's results as markdown tables, and the marked block of docs/BENCHMARKS.md they go in.

Each ``*_table`` function takes the whole results dict and returns a list of markdown lines
(empty when its section was not run); ``markdown`` joins them in the page's order.
"""

from __future__ import annotations

from pathlib import Path

from .stages import PROFILE_STAGES
from .targets import find, targets


def ms(x) -> str:
    """Seconds as milliseconds (three decimals under a second); empty for None."""
    return "" if x is None else f"{x * 1e3:.3f}" if x < 1 else f"{x * 1e3:.0f}"


def rate(x) -> str:
    """Sample-steps per second as millions; empty for None."""
    return "" if x is None else f"{x / 1e6:.3g}"


def header(results: dict) -> list[str]:
    """The run's machine, versions and method, one paragraph."""
    m = results["machine"]
    v = m["versions"]
    return [
        f"Run {m['date']} on **{m['device']}** ({m['backend']}, {m['device_count']} device(s)); "
        f"host CPU {m['cpu']}, "
        f"{m['cpu_cores']} cores. {m['dtype']}; jax {v.get('jax')}, jaxlib {v.get('jaxlib')}, "
        f"mujoco {v.get('mujoco')}, "
        f"mujoco-mjx {v.get('mujoco-mjx')}, numpy {v.get('numpy')}, Python {v.get('python')}. "
        f"XLA_FLAGS: `{m['xla_flags'] or '(none)'}`. Median of repeated calls after a warm-up "
        "call, device synchronised.",
        "",
    ]


def throughput_cells(r: dict, n: int) -> list[str]:
    """The cells of one N of a task's rollout table (MJX, floor, native)."""
    a, f, c = find(r["mjx"], N=n), find(r.get("floor"), N=n), find(r.get("native"), N=n)
    err = next(
        (
            row["error"][:60]
            for key in ("mjx", "floor")
            for row in r.get(key, [])
            if row["N"] == n and "error" in row
        ),
        "",
    )
    return [
        str(n),
        ms(a and a["median_s"]) or err,
        rate(a and a["sample_steps_per_s"]),
        ms(f and f["median_s"]),
        rate(f and f["sample_steps_per_s"]),
        f"{a['median_s'] / f['median_s']:.1f}x" if a and f else "",
        ms(c and c["median_s"]),
        rate(c and c["sample_steps_per_s"]),
        ms(c and c.get("score_s")),
        f"{a['compile_s']:.1f}" if a else "",
    ]


def agreement_line(r: dict) -> list[str]:
    """ "Same function?": how closely floor and native agree with the MJX rollout."""
    ag = r.get("agreement") or {}
    parts = [
        f"{k}: feasibility agrees on {100 * ag[k]['feasibility_agreement']:.1f}% of {ag['N']} "
        "samples, cost within "
        f"{ag[k]['max_relative_cost_difference']:.1e} (relative)"
        for k in ("floor", "native")
        if k in ag and ag[k]["max_relative_cost_difference"] is not None
    ]
    return ["", "Same function? " + "; ".join(parts) + "."] if parts else []


def rollouts_table(results: dict) -> list[str]:
    """Rollout throughput of each task: MJX, floor and native per N, and their agreement."""
    lines: list[str] = []
    for name, r in results.get("rollouts", {}).items():
        if "error" in r:
            lines += [f"Rollouts, {name}: failed: {r['error']}", ""]
            continue
        lines += [
            f"**Rollout throughput, {name}** (T = {r['horizon']}; cost + feasibility per sample; "
            "native = C MuJoCo on "
            f"{r['native_threads']} threads, states only, numpy scoring timed once beside it)",
            "",
            "| N | MJX ms | MJX Msteps/s | floor ms | floor Msteps/s | MJX / floor | native ms | "
            "native Msteps/s | native scoring ms | MJX compile s |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for n in sorted({row["N"] for key in ("mjx", "floor", "native") for row in r.get(key, [])}):
            lines.append("| " + " | ".join(throughput_cells(r, n)) + " |")
        lines += agreement_line(r) + [""]
    return lines


def planner_table(results: dict) -> list[str]:
    """Planner latency of each task: iteration and K-plan per N."""
    lines: list[str] = []
    for name, rows in results.get("planner", {}).items():
        if isinstance(rows, dict):
            lines += [f"Planner, {name}: failed: {rows['error']}", ""]
            continue
        lines += [
            f"**Planner latency, {name}** (one iteration = sample, N + 1 rollouts, weights, "
            "update; chained calls)",
            "",
            "| N | T | iteration ms | compile s | K | K-plan ms | plans/s | compile s |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for row in rows:
            it, plan = row["iteration"], row["plan"]
            lines.append(
                f"| {row['N']} | {row['horizon']} | {ms(it['median_s'])} | {it['compile_s']:.1f} | "
                f"{row['K']} | "
                f"{ms(plan['median_s'])} | {1 / plan['median_s']:.0f} | {plan['compile_s']:.1f} |"
            )
        lines.append("")
    return lines


def failed_sections(results: dict) -> list[str]:
    """One line per section that failed as a whole."""
    lines: list[str] = []
    for section in ("mpc", "levers", "profile", "xla_flags", "scaling", "cache"):
        if isinstance(results.get(section), dict) and "error" in results[section]:
            lines += [f"Section {section} failed: {results[section]['error']}", ""]
    return lines


def mpc_table(results: dict) -> list[str]:
    """The Dubins closed loop: one row per (method, plant), against the paper's runtime."""
    if not isinstance(results.get("mpc"), list):
        return []
    lines = [
        "**Dubins closed loop** (N = 1024; median over seeds; episode time excludes compilation)",
        "",
        "| method | plant | steps | reached goal | episode s | ms / MPC step | first compile s | "
        "paper s | paper / ours |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in results["mpc"]:
        if "error" in row:
            lines.append(
                f"| {row['method']} | {row.get('plant', '')} | failed: {row['error'][:120]} | | | "
                "| | | |"
            )
            continue
        paper = row.get("paper_runtime_s")
        ratio = f"{paper / row['wall_time_s']:.0f}x" if paper else ""
        lines.append(
            f"| {row['method']} | {row['plant']} | {row['steps']:.0f} | "
            f"{row['successes']}/{len(row['runs'])} | "
            f"{row['wall_time_s']:.3f} | {ms(row['time_per_step_s'])} | "
            f"{row['first_compile_s']:.1f} | {paper or ''} | {ratio} |"
        )
    return lines + [""]


def scaling_table(results: dict) -> list[str]:
    """Iteration time against N and T, and where the device stops being latency-bound."""
    scaling = results.get("scaling")
    if not scaling or "by_N" not in scaling:
        return []
    lines = [
        "**Scaling of one Dubins iteration**",
        "",
        "| N | T | iteration ms | per sample-step ns |",
        "|---:|---:|---:|---:|",
    ]
    for row in scaling["by_N"] + scaling["by_T"]:
        if "median_s" in row:
            lines.append(
                f"| {row['N']} | {row['horizon']} | {ms(row['median_s'])} | "
                f"{row['median_s'] / (row['N'] * row['horizon']) * 1e9:.2f} |"
            )
    knee = scaling.get("latency_bound")
    if knee:
        lines += [
            "",
            "Latency-bound (iteration under 2x the smallest N's) up to N = "
            f"{knee['flat_until_N']}; per-sample "
            f"time within 2x of its best from N = {knee['throughput_within_2x_from_N']}.",
        ]
    return lines + [""]


def levers_table(results: dict) -> list[str]:
    """One row per lever: rollout, iteration and K-plan times, and agreement with the first row."""
    levers = results.get("levers")
    if not isinstance(levers, list) or not levers:
        return []
    lines = [
        "**Levers** (Dubins; each row alone against the baseline; outputs compared with the first "
        "row)",
        "",
        "| lever | rollout N | rollout ms | kernels | iteration ms (N = 1024) | K-plan ms | "
        "rollout compile s | max cost diff | feasible agree |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in levers:
        if "error" in row:
            lines.append(f"| {row['lever']} | failed: {row['error'][:120]} | | | | | | | |")
            continue
        ro, it, plan = row["rollout"], row["iteration"], row.get("plan")
        lines.append(
            f"| {row['lever']}: {row['description']} | {ro['N']} | {ms(ro['median_s'])} | "
            f"{ro.get('kernels') or ''} | "
            f"{ms(it['median_s'])} | {ms(plan and plan['median_s'])} | {ro['compile_s']:.1f} | "
            f"{row['max_cost_difference_vs_first']:.1e} | "
            f"{100 * row['feasibility_agreement_vs_first']:.1f}% |"
        )
    return lines + [""]


def _mpc_size(scene: dict) -> str:
    """ "K = 1, N = 256, 30 steps": the planner of a solver scene's MPC-step rows."""
    first = next(iter(scene["mpc_step"].values()))
    return f"K = {first['K']}, N = {first['N']}, {first['steps']} steps"


def solver_table(results: dict) -> list[str]:
    """The ``solver`` section: per scene, each [planner.model] row against the MJCF as written,
    and what C MuJoCo's solver needed on the same controls."""
    solver = results.get("solver")
    if not isinstance(solver, dict):
        return []
    lines = [
        "**Solver settings of the planning model** (`[planner.model]`; one rollout program of N "
        "sample-like controls per row, rows interleaved; states compared with the MJCF as "
        f"written; rule: {solver.get('rule', '')})",
        "",
        "| scene | [planner.model] | rollout ms | compile s | kernels | while loops | "
        "max abs dq | max cost diff | feasible agree |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    notes = []
    for name, scene in solver.items():
        if not isinstance(scene, dict) or "rows" not in scene and "error" not in scene:
            continue
        if "error" in scene:
            lines.append(f"| {name} | failed: {scene['error'][:120]} | | | | | | | |")
            continue
        for row in scene["rows"]:
            mark = " (chosen)" if row["label"] == scene["chosen"] and row["options"] else ""
            lines.append(
                f"| {name} (N {scene['N']}, T {scene['T']}) | {row['label']}{mark} | "
                f"{ms(row['median_s'])} | {row['compile_s']:.1f} | {row['kernels'] or ''} | "
                f"{row['while_loops']} | {row['max_qpos_difference']:.1e} | "
                f"{row['max_cost_difference']:.1e} | {100 * row['feasibility_agreement']:.1f}% |"
            )
        work = scene["c_mujoco_solver"]
        mpc = "; ".join(
            f"{key} {value['ms_per_step']:.2f} ms"
            for key, value in scene.get("mpc_step", {}).items()
        )
        notes.append(
            f"- {name}: {scene['constraint_rows']} constraint rows at the start; C MuJoCo on the "
            f"same controls: {work['iterations_mean']:.2f} solver iterations per step (at most "
            f"{work['iterations_max']} of {work['limit_iterations']}), "
            f"{work['ls_evaluations_mean']:.2f} line-search evaluations per iteration (at most "
            f"{work['ls_evaluations_max']} of {work['limit_ls_iterations']}); chosen: "
            f"{scene['chosen']}, {scene['speedup']:.2f}x the MJCF as written"
            + (f"; MPC step on the MJX plant ({_mpc_size(scene)}): {mpc}" if mpc else "")
        )
    return lines + [""] + notes + [""]


def profile_table(results: dict) -> list[str]:
    """Each stage of an MJX step alone, per N: microseconds, kernels, megabytes moved."""
    profile = results.get("profile")
    if not isinstance(profile, list) or not profile:
        return []
    sizes = [row["N"] for row in profile]
    lines = [
        "**Where an MJX step's time goes** (Dubins; each stage alone, one jitted call on N states "
        "of "
        "mjx.Data: us per call, an upper bound, since a lone call costs more than the same work "
        "inside the rollout's "
        "loop; kernels = static count; MB = XLA's estimate of bytes read + written)",
        "",
        "| stage | " + " | ".join(f"N = {n} us | kernels | MB" for n in sizes) + " |",
        "|---|" + "---:|---:|---:|" * len(sizes),
    ]
    for stage in PROFILE_STAGES:
        cells = []
        for row in profile:
            st = row["stages"].get(stage, {})
            mb = st.get("bytes_accessed")
            cells += [
                f"{st['median_s'] * 1e6:.0f}" if "median_s" in st else "failed",
                str(st.get("kernels") or ""),
                f"{mb / 1e6:.1f}" if mb else "",
            ]
        lines.append(f"| {stage} | " + " | ".join(cells) + " |")
    cells = []
    for row in profile:
        f = row.get("floor_one_step")
        cells += [f"{f['median_s'] * 1e6:.0f}" if f else "", "", ""]
    return lines + ["| floor: one step + scoring | " + " | ".join(cells) + " |", ""]


def xla_flags_table(results: dict) -> list[str]:
    """The levers of each XLA_FLAGS child process, with native timed in the same child."""
    flags = results.get("xla_flags")
    if not isinstance(flags, list) or not flags:
        return []
    lines = [
        "**XLA_FLAGS variants** (child process each; native = `mujoco.rollout` of the iteration's "
        "N rollouts, timed in the same child)",
        "",
        "| flags | lever | rollout ms | iteration ms | K-plan ms | native ms | rollout compile s |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for row in flags:
        if "error" in row:
            lines.append(f"| `{row['xla_flags']}` | failed | | | | | |")
            continue
        for lever in row["levers"] if isinstance(row["levers"], list) else []:
            if "rollout" in lever:
                plan, native = lever.get("plan"), lever.get("native_rollout")
                lines.append(
                    f"| `{row['xla_flags']}` | {lever['lever']} | "
                    f"{ms(lever['rollout']['median_s'])} | "
                    f"{ms(lever['iteration']['median_s'])} | {ms(plan and plan['median_s'])} | "
                    f"{ms(native and native['median_s'])} | {lever['rollout']['compile_s']:.1f} |"
                )
    return lines + [""]


def cache_table(results: dict) -> list[str]:
    """The CLI's first plan with no cache, a cold cache and a warm one."""
    cache = results.get("cache")
    if not cache or "task" not in cache:
        return []
    lines = [
        f"**First plan from the CLI** (`mjx-mppi plan {cache['task']}` in a fresh process; "
        "persistent compilation cache via "
        "MJX_MPPI_COMPILATION_CACHE: off, then a new empty folder, then the same folder again)",
        "",
        "| cache | process s | plan s (compile + run) |",
        "|---|---:|---:|",
    ]
    for label in ("no_cache", "cold_cache", "warm_cache"):
        e = cache.get(label, {})
        lines.append(
            f"| {label.replace('_', ' ')} | {e.get('process_s', float('nan')):.2f} | "
            f"{e.get('plan_wall_time_s', float('nan')):.2f} |"
        )
    return lines + [""]


def targets_table(results: dict) -> list[str]:
    """The targets, met or not; those of the other kind of machine in parentheses."""
    goals = results.get("targets") or targets(results)
    if not goals:
        return []
    lines = ["**Targets**", "", "| target | this run | met |", "|---|---:|---|"]
    for g in goals:
        verdict = (
            ("yes" if g["met"] else "**no**")
            if g["applies"]
            else ("(yes)" if g["met"] else "(no)") + " not this machine's target"
        )
        lines.append(f"| {g['target']} | {g['value']} | {verdict} |")
    return lines + [""]


def comparison_table(results: dict) -> list[str]:
    """``--against``'s table (``against.comparison_table``)."""
    from .against import comparison_table as table

    return table(results)


TABLES = (
    header,
    rollouts_table,
    planner_table,
    failed_sections,
    mpc_table,
    scaling_table,
    levers_table,
    solver_table,
    profile_table,
    xla_flags_table,
    cache_table,
    targets_table,
    comparison_table,
)
"""The parts of a run's markdown, in order."""


def markdown(results: dict) -> str:
    """The run as markdown tables (the block written into docs/BENCHMARKS.md)."""
    return "\n".join(line for table in TABLES for line in table(results))


def write_markdown_block(path: Path, label: str, text: str) -> None:
    """Replace (or append) the block between ``<!-- bench:LABEL:begin/end -->`` markers."""
    begin, end = f"<!-- bench:{label}:begin -->", f"<!-- bench:{label}:end -->"
    body = f"{begin}\n{text.rstrip()}\n{end}"
    old = path.read_text() if path.is_file() else "# Benchmarks\n"
    if begin in old and end in old:
        new = old[: old.index(begin)] + body + old[old.index(end) + len(end) :]
    else:
        new = old.rstrip() + "\n\n" + body + "\n"
    path.write_text(new)
