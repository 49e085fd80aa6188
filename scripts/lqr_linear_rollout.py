"""A pure-JAX rollout of a linear task, from its stacked QP, for the LQR figure.

The MJX rollout of the double integrator costs about 16 ms per planner iteration at N = 1000 on
two CPU cores, too slow for the paper's 20,000 iterations on a dozen curves. This module rolls
out the same dynamics as one matrix product, ``x = M u + F x_0``, with M taken from
``mjx_mppi.baselines.lqr_qp`` (itself measured from C MuJoCo rollouts of the model MJX steps)
and F the free response identified from M. Cost and feasibility reuse the library's own definitions:
the cost is
``mjx_mppi.tasks._task.quadratic_cost`` and the violation bits are those of
``mjx_mppi.sim._rollout``
(control bound under ``reject``, state bound at steps 1..T, non-finite state). Only the
figure script and its test use it; the library's job is MJX.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi import Task, Trajectory
from mjx_mppi.baselines._baselines import LqrQp
from mjx_mppi.sim import Rollout
from mjx_mppi.sim._rollout import CONTROL_BOUND, NON_FINITE, STATE_BOUND
from mjx_mppi.tasks._task import quadratic_cost


def free_response(qp: LqrQp, state_dim: int, *, tol: float = 1e-6) -> np.ndarray:
    """F (T*n, n) with block t-1 equal to A^t, so that ``x = M u + F x_0``.

    The first control's column block of M is the Krylov sequence ``B, AB, ..., A^(T-1) B``;
    for a controllable, time-invariant system it fixes A by least squares,
    ``[AB .. A^(T-1)B] = A [B .. A^(T-2)B]``. Raises ``ValueError`` if the identified A does not
    reproduce M (time-varying or uncontrollable dynamics, where this model does not apply).
    """
    T, nu, n = qp.horizon, qp.nu, state_dim
    krylov = qp.M[:, :nu].reshape(T, n, nu)
    before = np.concatenate(list(krylov[:-1]), axis=1)
    after = np.concatenate(list(krylov[1:]), axis=1)
    if np.linalg.matrix_rank(before, tol=tol * max(1.0, np.abs(before).max())) < n:
        raise ValueError(
            f"the stacked QP's dynamics are not controllable over horizon {T}, so A cannot be "
            "identified "
            "from M; this linear rollout needs a controllable linear task"
        )
    A = np.linalg.lstsq(before.T, after.T, rcond=None)[0].T
    powers = [np.linalg.matrix_power(A, k) for k in range(T + 1)]
    rebuilt = np.zeros_like(qp.M)
    for t in range(1, T + 1):
        for j in range(t):
            rebuilt[(t - 1) * n : t * n, j * nu : (j + 1) * nu] = powers[t - 1 - j] @ krylov[0]
    error = np.abs(rebuilt - qp.M).max()
    if error > tol * max(1.0, np.abs(qp.M).max()):
        raise ValueError(
            f"x_t = A x_(t-1) + B u_(t-1) with one A reproduces M only to {error:.3g}; the "
            "dynamics are not "
            "linear time-invariant, so use the MJX rollout"
        )
    return np.concatenate(powers[1:], axis=0)


def make_linear_rollout(task: Task, qp: LqrQp):
    """The batched rollout ``(controls (N, T, nu), qpos0 (nq,), qvel0 (nv,), params) -> Rollout`` of
    a
    linear task, a drop-in for ``Planner(..., rollout=...)``.

    ``body_pos`` is NaN: body positions are not part of the linear model, and neither the cost
    nor feasibility reads them (the figure logs no samples). ``obstacle_distance`` is inf.
    """
    if task.control_bounds != "reject" or task.obstacles is not None or not task.is_quadratic:
        raise ValueError(
            "make_linear_rollout models the paper's LQR setting only: control_bounds='reject', no "
            "obstacles, "
            f"the quadratic task cost; {task!r} differs, so use the MJX rollout"
        )
    nq, nv, T, nu = task.mj_model.nq, task.mj_model.nv, task.horizon, task.nu
    dtype = jnp.result_type(float)
    M = jnp.asarray(qp.M, dtype)
    F = jnp.asarray(free_response(qp, nq + nv), dtype)
    lower, upper = jnp.asarray(task.ctrl_lower, dtype), jnp.asarray(task.ctrl_upper, dtype)
    state_lower = jnp.asarray(qp.state_lower.reshape(T, nq + nv), dtype)
    state_upper = jnp.asarray(qp.state_upper.reshape(T, nq + nv), dtype)
    cost_fn = jax.vmap(quadratic_cost, in_axes=(0, None))
    defaults = {k: jnp.asarray(v, dtype) for k, v in task.params.items()}

    def rollout(controls, qpos0, qvel0, params=None) -> Rollout:
        num = controls.shape[0]
        start = jnp.concatenate([qpos0, qvel0]).astype(dtype)
        states = (controls.reshape(num, T * nu) @ M.T + F @ start).reshape(num, T, nq + nv)
        qpos = jnp.concatenate(
            [jnp.broadcast_to(start[:nq], (num, 1, nq)), states[..., :nq]], axis=1
        )
        qvel = jnp.concatenate(
            [jnp.broadcast_to(start[nq:], (num, 1, nv)), states[..., nq:]], axis=1
        )
        body_pos = jnp.full((num, T + 1, 3), jnp.nan, dtype)
        cost = cost_fn(
            Trajectory(qpos=qpos, qvel=qvel, controls=controls, body_pos=body_pos),
            defaults if params is None else params,
        )
        finite = jnp.isfinite(states).all(axis=(1, 2)) & jnp.isfinite(cost)
        out_of_bounds = ((states < state_lower) | (states > state_upper)).any(axis=(1, 2))
        control_violation = ((controls < lower) | (controls > upper)).any(axis=(1, 2))
        violation = (
            control_violation.astype(jnp.int32) * CONTROL_BOUND
            + out_of_bounds.astype(jnp.int32) * STATE_BOUND
            + (~finite).astype(jnp.int32) * NON_FINITE
        )
        return Rollout(
            qpos=qpos,
            qvel=qvel,
            controls=controls,
            body_pos=body_pos,
            obstacle_distance=jnp.full((num,), jnp.inf, dtype),
            cost=jnp.where(finite, cost, jnp.inf),
            violation=violation,
            feasible=violation == 0,
        )

    return rollout
