"""The ``profile`` section: where one MJX step's time goes, stage by stage."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from mjx_mppi.sim._rollout import make_geometry

from .baselines import sample_controls, scored_rollout
from .timing import bytes_accessed, compile_timed, error_text, kernel_count, time_calls

PROFILE_STAGES = (
    "kinematics",
    "com_pos",
    "crb",
    "factor_m",
    "transmission",
    "fwd_position",
    "fwd_velocity",
    "fwd_actuation",
    "fwd_acceleration",
    "implicit",
    "forward",
    "step",
    "obstacle_distance",
)
"""The pieces of ``mjx.step`` (implicitfast: forward = fwd_position, fwd_velocity, fwd_actuation,
fwd_acceleration; then implicit), each timed alone on a batch of N states, and the rollout's
closed-form obstacle distance (``mjx_mppi.sim._rollout.make_geometry``). No MJX collision pass runs:
task models with obstacles have contacts off."""


def written_fields(stage, data):
    """``stage`` returning only the output leaves it computes, not those it passes through
    unchanged (found in its jaxpr), so a stage timed alone pays no copies of untouched fields.
    ``data``: the batched ``mjx.Data`` (leaves with a leading N axis) it is traced on."""
    jaxpr = jax.make_jaxpr(stage)(data).jaxpr
    inputs = set(jaxpr.invars)
    keep = [
        i
        for i, var in enumerate(jaxpr.outvars)
        if not (hasattr(var, "aval") and not hasattr(var, "val") and var in inputs)
    ]
    return lambda d: [jax.tree.leaves(stage(d))[i] for i in keep]


def profile_states(task, n: int):
    """N states of ``mjx.Data`` (leaves (N, ...)) after one forward pass, qpos (N, nq) the start
    plus noise: the stages read what the stages before them wrote."""
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    model = task.mjx_model
    dtype = jnp.result_type(float)
    qpos = jnp.asarray(task.qpos0, dtype) + 0.1 * jax.random.normal(
        jax.random.key(2), (n, task.mj_model.nq), dtype
    )
    template = mjx.make_data(model)
    ctrl = jnp.broadcast_to(jnp.asarray(task.ctrl_fixed, dtype), (n, task.mj_model.nu))
    return jax.jit(jax.vmap(lambda q, u: mjx.forward(model, template.replace(qpos=q, ctrl=u))))(
        qpos, ctrl
    )


def stage_function(task, stage: str, data):
    """The jitted stage, batched over the N states of ``data``: ``mjx.<stage>`` (written
    fields only) or the obstacle distance ``data -> (N,)``."""
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    if stage == "obstacle_distance":
        geometry = make_geometry(task)
        return jax.jit(jax.vmap(lambda d: geometry(d)[1]))
    fn = getattr(mjx, stage)
    model = task.mjx_model
    return jax.jit(written_fields(jax.vmap(lambda d: fn(model, d)), data))


def time_stage(task, stage: str, data, config) -> dict:
    """Time, compile seconds, kernels and bytes of one stage on the N states in ``data``."""
    compiled, compile_s = compile_timed(stage_function(task, stage, data), data)
    timing = time_calls(lambda: compiled(data), config)
    return {
        **timing,
        "compile_s": compile_s,
        "kernels": kernel_count(compiled),
        "bytes_accessed": bytes_accessed(compiled),
    }


def floor_one_step(task, n: int, floor, config) -> dict:
    """One step of the floor plus its scoring, on controls (N, 1, nu)."""
    one_step = dataclasses.replace(task, horizon=1)
    floor_fn = scored_rollout(floor.make_floor(one_step), task)
    controls = sample_controls(one_step, n)
    compiled, _ = compile_timed(floor_fn, controls)
    return time_calls(lambda: compiled(controls), config)


def bench_profile(task, config, floor, log) -> list[dict]:
    """Where one MJX step's time goes: each stage alone, vmapped over N states (each N of
    ``config.profile_sizes``), against one step of the floor."""
    rows = []
    for n in config.profile_sizes:
        data = profile_states(task, n)
        row: dict[str, Any] = {"N": n, "stages": {}}
        for stage in PROFILE_STAGES:
            if stage == "obstacle_distance" and task.obstacles is None:
                continue
            try:
                row["stages"][stage] = time_stage(task, stage, data, config)
            # A stage that fails is recorded; the others go on.
            except Exception as exc:
                row["stages"][stage] = {"error": error_text(exc)}
        if floor is not None:
            row["floor_one_step"] = floor_one_step(task, n, floor, config)
        rows.append(row)
        stages = "  ".join(
            f"{k} {v['median_s'] * 1e6:.0f}" for k, v in row["stages"].items() if "median_s" in v
        )
        log(f"  profile N={n}: (us) {stages}")
    return rows
