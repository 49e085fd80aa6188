"""The issue's performance targets, evaluated on one run's results."""

from __future__ import annotations


def find(rows, **match) -> dict | None:
    """The first row of ``rows`` without an error whose fields equal ``match``."""
    return next(
        (
            r
            for r in (rows if isinstance(rows, list) else [])
            if all(r.get(k) == v for k, v in match.items()) and "error" not in r
        ),
        None,
    )


def target(name: str, value: str, met: bool, applies: bool) -> dict:
    """One target row: ``applies`` says whether it is this machine's target (GPU or CPU)."""
    return {"target": name, "value": value, "met": bool(met), "applies": bool(applies)}


def rollout_target(rollouts: dict, gpu: bool) -> list[dict]:
    """MJX Dubins rollouts at the largest N within 5x of the JAX floor."""
    n_big = max((r["N"] for r in rollouts.get("mjx", []) if "median_s" in r), default=None)
    floor_row = find(rollouts.get("floor"), N=n_big) if n_big else None
    if not floor_row:
        return []
    ratio = find(rollouts["mjx"], N=n_big)["median_s"] / floor_row["median_s"]
    return [
        target(
            f"Dubins rollouts at N = {n_big} within 5x of the JAX floor",
            f"{ratio:.1f}x",
            ratio <= 5,
            gpu and n_big == 131072,
        )
    ]


def cpu_target(results: dict, iteration_s: float, native: dict, gpu: bool) -> dict:
    """The CPU target: the N = 1024 iteration no slower than native ``mujoco.rollout`` of the
    same rollouts. The sharded iteration of an XLA_FLAGS child (with native timed beside it in
    that child, see ``levers.native_beside``) replaces the one-device pair where there is one."""
    how, t, reference = "one device", iteration_s, native["median_s"]
    variants = results.get("xla_flags")
    for variant in variants if isinstance(variants, list) else []:
        lever = find(variant.get("levers", []), lever="shard_batch")
        if lever and "iteration" in lever and "native_rollout" in lever:
            t, reference = lever["iteration"]["median_s"], lever["native_rollout"]["median_s"]
            how = (
                f"{variant['xla_flags'].split('=')[-1]} host devices, samples sharded, native "
                "timed beside it"
            )
    return target(
        "CPU: iteration no slower than native mujoco.rollout of the same rollouts",
        f"{t * 1e3:.1f} ms ({how}) vs {reference * 1e3:.1f} ms",
        t <= reference,
        not gpu,
    )


def planner_targets(results: dict, rollouts: dict, gpu: bool) -> list[dict]:
    """The N = 1024 iteration under 1 ms, the K-plan at 100 Hz, and the CPU target."""
    planner = results.get("planner")
    row = find(planner.get("dubins_car") if isinstance(planner, dict) else None, N=1024)
    if not row:
        return []
    t, p = row["iteration"]["median_s"], row["plan"]["median_s"]
    out = [
        target("one iteration at N = 1024, T = 20 under 1 ms", f"{t * 1e3:.3f} ms", t < 1e-3, gpu),
        target(
            f"K = {row['K']} plan at 100 Hz (under 10 ms)",
            f"{p * 1e3:.2f} ms ({1 / p:.0f} Hz)",
            p < 1e-2,
            gpu,
        ),
    ]
    native = find(rollouts.get("native"), N=1024)
    if native:
        out.append(cpu_target(results, t, native, gpu))
    return out


def targets(results: dict) -> list[dict]:
    """The issue's targets, evaluated on this run's numbers (rows of ``target``)."""
    rollouts = results.get("rollouts", {}).get("dubins_car", {})
    gpu = results.get("machine", {}).get("backend") == "gpu"
    out = rollout_target(rollouts, gpu) + planner_targets(results, rollouts, gpu)
    mpc = results.get("mpc")
    for row in mpc if isinstance(mpc, list) else []:
        if "wall_time_s" in row and row.get("paper_runtime_s"):
            out.append(
                target(
                    f"{row['method']} episode ({row['plant']} plant) under a tenth of the paper's "
                    f"{row['paper_runtime_s']} s",
                    f"{row['wall_time_s']:.3f} s",
                    row["wall_time_s"] < row["paper_runtime_s"] / 10,
                    gpu,
                )
            )
    return out
