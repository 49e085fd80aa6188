"""Hand-written pure-JAX rollouts of the two bundled models: the floor for the MJX rollout.

Each model's dynamics are written out in closed form (no MJX, no generic rigid-body code), with
the same cost and the same feasibility test as ``mjx_mppi.sim._rollout``: control bounds
(``controls = "reject"``), state bounds at steps 1..T, finite states, and for the Dubins car the
car-pillar clearance at states 1..T. What this costs on a device is about the least any
rollout of these problems can cost there, so ``scripts/bench.py`` reports the MJX rollout as a
multiple of it.

- Double integrator (paper section 5.1): ``x_{t+1} = [[1, dt], [0, 1]] x_t + [dt^2/2, dt] u_t / m``
  (dt = 1, m = 1: the paper's A and B), which MJX's RK4 integrates exactly.
- Dubins car (section 5.2): ``x_{t+1} = x_t + [v cos th_t, v sin th_t, w_t] dt``; the velocity
  after a step is the one commanded during it. The pillars are vertical capsules whose segment
  spans the car's height, so the car-pillar signed distance is the planar
  ``|p - c| - r_pillar - r_car`` (docs/dubins_scene.md).

``make_floor(task)`` returns ``(controls (N, T, nu), qpos0 (nq,), qvel0 (nv,)) -> (cost (N,),
feasible (N,))``, unjitted and batched. ``evaluate`` is the shared cost/feasibility of a batch of
trajectories, written for either numpy or jax.numpy, so the native C MuJoCo baseline scores its
states with the same arithmetic.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np


class Pillars(NamedTuple):
    """Planar obstacle discs: centres (P, 2), clearance radii (P,) = pillar + car radius."""

    centres: Any
    radii: Any


def pillars(task) -> Pillars | None:
    """The task's obstacles as planar discs; ``ValueError`` if they are not vertical capsules
    spanning the robot sphere's height (then the planar formula would be wrong)."""
    spec = task.obstacles
    if spec is None:
        return None
    m = task.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = task.qpos0
    mujoco.mj_kinematics(m, data)
    if (
        len(spec.robot_geoms) != 1
        or m.geom_type[spec.robot_geoms[0]] != mujoco.mjtGeom.mjGEOM_SPHERE
    ):
        raise ValueError("the floor rollout models the robot as one sphere")
    robot = spec.robot_geoms[0]
    car_z, car_r = data.geom_xpos[robot, 2], m.geom_size[robot, 0]
    centres, radii = [], []
    for g in spec.obstacle_geoms:
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        half = m.geom_size[g, 1]
        z = data.geom_xpos[g, 2]
        if (
            m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE
            or abs(abs(axis[2]) - 1) > 1e-9
            or not z - half <= car_z <= z + half
        ):
            raise ValueError(
                f"obstacle geom {g} is not a vertical capsule spanning the car's height"
            )
        centres.append(data.geom_xpos[g, :2].copy())
        radii.append(m.geom_size[g, 0] + car_r)
    return Pillars(np.array(centres), np.array(radii))


def evaluate(task, qpos, qvel, controls, clearance, xp=jnp):
    """Cost (N,) and feasibility (N,) of trajectories, as ``mjx_mppi.sim._rollout`` computes them.

    qpos (N, T+1, nq), qvel (N, T+1, nv) with index 0 the start; controls (N, T, nu) the decision
    controls; clearance (N,) the smallest obstacle distance over states 1..T (inf without
    obstacles). ``xp`` is numpy or jax.numpy.
    """
    f = {
        k: xp.asarray(getattr(task, k), qpos.dtype)
        for k in (
            "qpos_target",
            "qvel_target",
            "qpos_weight",
            "qvel_weight",
            "terminal_qpos_weight",
            "terminal_qvel_weight",
            "control_weight",
        )
    }
    dq = qpos[:, 1:] - f["qpos_target"]
    dv = qvel[:, 1:] - f["qvel_target"]
    cost = (
        xp.sum(dq**2 * f["qpos_weight"], axis=(1, 2))
        + xp.sum(dv**2 * f["qvel_weight"], axis=(1, 2))
        + xp.sum(dq[:, -1] ** 2 * f["terminal_qpos_weight"], axis=1)
        + xp.sum(dv[:, -1] ** 2 * f["terminal_qvel_weight"], axis=1)
        + xp.sum(controls**2 * f["control_weight"], axis=(1, 2))
    )
    lo, hi = xp.asarray(task.ctrl_lower, qpos.dtype), xp.asarray(task.ctrl_upper, qpos.dtype)
    in_bounds = (
        xp.all(
            (qpos[:, 1:] >= xp.asarray(task.qpos_lower, qpos.dtype))
            & (qpos[:, 1:] <= xp.asarray(task.qpos_upper, qpos.dtype)),
            axis=(1, 2),
        )
        & xp.all(
            (qvel[:, 1:] >= xp.asarray(task.qvel_lower, qpos.dtype))
            & (qvel[:, 1:] <= xp.asarray(task.qvel_upper, qpos.dtype)),
            axis=(1, 2),
        )
        & xp.all((controls >= lo) & (controls <= hi), axis=(1, 2))
    )
    finite = (
        xp.all(xp.isfinite(qpos), axis=(1, 2))
        & xp.all(xp.isfinite(qvel), axis=(1, 2))
        & xp.isfinite(cost)
    )
    margin = task.obstacles.margin if task.obstacles is not None else 0.0
    feasible = in_bounds & finite & (clearance >= margin)
    return xp.where(finite, cost, xp.inf), feasible


def planar_clearance(discs: Pillars, xy, xp=jnp):
    """Smallest ``|p - c| - r`` over discs for points xy (..., 2) -> (...)."""
    d = xy[..., None, :] - xp.asarray(discs.centres, xy.dtype)
    return xp.min(xp.sqrt(xp.sum(d**2, axis=-1)) - xp.asarray(discs.radii, xy.dtype), axis=-1)


def _check_controls(task, names):
    """``ValueError`` unless the task's decision actuators are ``names``, in that order."""
    decision = [task.mj_model.actuator(int(i)).name for i in task.decision_actuators]
    if decision != names:
        raise ValueError(
            f"floor for {task.name}: expected decision actuators {names}, got {decision}"
        )


def dubins_floor(task):
    """Batched floor rollout of the Dubins car task."""
    _check_controls(task, ["yaw_rate"])
    m = task.mj_model
    forward = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "forward")
    lateral = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "lateral")
    if task.ctrl_fixed[lateral] != 0:
        raise ValueError("the floor rollout models a car without side slip (lateral = 0)")
    speed, dt = float(task.ctrl_fixed[forward]), float(m.opt.timestep)
    discs = pillars(task)
    dtype = jnp.result_type(float)

    lo, hi = float(task.ctrl_lower[0]), float(task.ctrl_upper[0])

    def single(controls, qpos0, qvel0):
        """One car: controls (T, 1), qpos0 (3,) -> qpos (T, 3), qvel (T, 3) after steps 1..T."""
        w = jnp.clip(controls[:, 0], lo, hi)  # MuJoCo clamps ctrl to ctrlrange before acting

        def step(x, w_t):
            """One Euler step of the state x (3,) under yaw rate w_t (): (x', (x', velocity
            (3,)))."""
            vel = jnp.stack([speed * jnp.cos(x[2]), speed * jnp.sin(x[2]), w_t])
            x = x + vel * dt
            return x, (x, vel)

        _, (qpos, qvel) = jax.lax.scan(step, qpos0, w, unroll=True)
        return qpos, qvel

    def rollout(controls, qpos0, qvel0, params=None):
        """controls (N, T, 1), qpos0 (3,), qvel0 (3,) -> (cost (N,), feasible (N,)); the
        task's default parameters are compiled in (``params`` is accepted and ignored)."""
        controls = controls.astype(dtype)
        qpos, qvel = jax.vmap(single, in_axes=(0, None, None))(controls, qpos0, qvel0)
        clearance = (
            planar_clearance(discs, qpos[..., :2]).min(axis=1)
            if discs is not None
            else jnp.full(controls.shape[0], jnp.inf, dtype)
        )
        n = controls.shape[0]
        qpos = jnp.concatenate([jnp.broadcast_to(qpos0, (n, 1, qpos0.shape[0])), qpos], axis=1)
        qvel = jnp.concatenate([jnp.broadcast_to(qvel0, (n, 1, qvel0.shape[0])), qvel], axis=1)
        return evaluate(task, qpos, qvel, controls, clearance)

    return rollout


def double_integrator_floor(task):
    """Batched floor rollout of the double integrator task (exact constant-force update)."""
    _check_controls(task, ["u"])
    m = task.mj_model
    dt = float(m.opt.timestep)
    gain = float(m.actuator_gear[0, 0]) / float(m.body_mass[m.jnt_bodyid[0]])
    lo, hi = float(task.ctrl_lower[0]), float(task.ctrl_upper[0])
    dtype = jnp.result_type(float)

    def rollout(controls, qpos0, qvel0, params=None):
        """controls (N, T, 1), qpos0 (1,), qvel0 (1,) -> (cost (N,), feasible (N,)); the
        task's default parameters are compiled in (``params`` is accepted and ignored)."""
        controls = controls.astype(dtype)
        n = controls.shape[0]
        acc = gain * jnp.clip(controls[..., 0], lo, hi)  # (N, T); MuJoCo clamps ctrl to ctrlrange

        def step(x, a):
            """Exact constant-acceleration step of (p (N,), v (N,)) under a (N,)."""
            p, v = x
            p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
            return (p, v), (p, v)

        start = (jnp.full(n, qpos0[0], dtype), jnp.full(n, qvel0[0], dtype))
        _, (p, v) = jax.lax.scan(step, start, acc.T, unroll=True)  # (T, N)
        qpos = jnp.concatenate([start[0][None], p]).T[..., None]
        qvel = jnp.concatenate([start[1][None], v]).T[..., None]
        return evaluate(task, qpos, qvel, controls, jnp.full(n, jnp.inf, dtype))

    return rollout


FLOORS = {"dubins_car": dubins_floor, "double_integrator": double_integrator_floor}


def make_floor(task):
    """The floor rollout for a bundled task, by name; ``KeyError`` for other tasks."""
    return FLOORS[task.name](task)
