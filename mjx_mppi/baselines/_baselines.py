"""Reference solutions and baselines from the paper's experiments.

- ``lqr_qp(task)``: the stacked QP of the appendix (``x = M u + b``, ``Q_qp``, ``c``) built from
  rollouts of the task's model (C MuJoCo, float64), for tasks with linear dynamics and the
  quadratic task cost.
- ``solve_qp(qp)``: its exact optimum with CVXPY (the paper's reference f*).
- ``project_onto_feasible(qp, u)``: Euclidean projection onto the polytope C, through CVXPY.
- ``finite_difference_descent``: the appendix's baseline, projected descent with a Gaussian
  finite-difference gradient estimate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_mppi._errors import TaskError, require_extra
from mjx_mppi.tasks import _model_check as model_check
from mjx_mppi.tasks._model_check import quiet_mujoco_warnings
from mjx_mppi.tasks._task import Task


@dataclasses.dataclass(frozen=True)
class LqrQp:
    """``min 1/2 u^T Q u + c^T u + constant`` s.t. ``lower <= u <= upper``,
    ``state_lower <= M u + b <= state_upper``.

    u (m,) is the flattened control sequence (T*nu); the stacked state ``x = M u + b`` holds
    (qpos_t, qvel_t) for t = 1..T, so M is (T*(nq+nv), m). ``constant`` makes the objective
    equal to the task's rollout cost.
    """

    M: np.ndarray
    b: np.ndarray
    Q: np.ndarray
    c: np.ndarray
    constant: float
    lower: np.ndarray
    upper: np.ndarray
    state_lower: np.ndarray
    state_upper: np.ndarray
    horizon: int
    nu: int

    def objective(self, u) -> float:
        """The QP objective including the constant, i.e. the rollout cost, for u (T, nu) or (m,)."""
        u = np.asarray(u, np.float64).reshape(-1)
        return float(0.5 * u @ self.Q @ u + self.c @ u + self.constant)

    def is_feasible(self, u, tol: float = 1e-6) -> bool:
        """u (T, nu) or (m,) satisfies the control and state bounds within ``tol``."""
        u = np.asarray(u, np.float64).reshape(-1)
        x = self.M @ u + self.b
        return bool(
            np.all(u >= self.lower - tol)
            and np.all(u <= self.upper + tol)
            and np.all(x >= self.state_lower - tol)
            and np.all(x <= self.state_upper + tol)
        )


def state_responses(task: Task, controls: np.ndarray) -> np.ndarray:
    """The states (qpos_t, qvel_t), t = 1..T, of C MuJoCo rollouts of the task's model from its
    start under decision controls (B, T, nu), in float64: (B, T, nq + nv). Each control is
    applied as the planner's rollout applies it (``Task.plant_controls``: clipped under
    ``control_bounds = "clip"``, the fixed actuators at ``ctrl_fixed``, held for
    ``control_period`` simulation steps)."""
    m, period = task.mj_model, task.control_period
    data = mujoco.MjData(m)
    data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    start = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, data, start, spec)
    states, _ = mj_rollout.rollout(m, data, start[None], task.plant_controls(controls))
    states = states[
        :, period - 1 :: period
    ]  # the state after each control step's last simulation step
    # A full-physics state is ordered by mjtState bit: time, qpos, qvel, ...
    qpos_at = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)
    qvel_at = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS)
    return np.concatenate(
        [states[..., qpos_at : qpos_at + m.nq], states[..., qvel_at : qvel_at + m.nv]], axis=2
    )


def nonlinearity(model: mujoco.MjModel) -> str | None:
    """Why MuJoCo's dynamics of ``model`` may not be affine in (state, control), or None where
    they provably are: slide joints only (a constant mass matrix), no contact that can happen
    (disabled, or no geom pair passes the contype/conaffinity filter, no explicit pair), no
    constraint (disabled, or no joint limit, equality, tendon limit or dry friction), joint
    transmissions with fixed gain and affine bias, no activation clamp and no fluid forces.
    The QP reference's numeric probe tests only the controls it tries; this is the proof."""
    return next(_nonlinearities(model), None)


def _nonlinearities(model: mujoco.MjModel):
    """Each reason ``nonlinearity`` finds, in its order (a generator: the first is enough)."""
    obj = mujoco.mjtObj

    def name(kind, i):
        return mujoco.mj_id2name(model, kind, i) or f"#{i}"

    for j in np.flatnonzero(model.jnt_type != int(mujoco.mjtJoint.mjJNT_SLIDE)):
        kind = mujoco.mjtJoint(model.jnt_type[j]).name[6:].lower()
        yield f"joint {name(obj.mjOBJ_JOINT, j)!r} is a {kind} joint (rotations are nonlinear)"
    for source in model_check.contact_sources(model):
        yield f"{source} (contacts are nonlinear)" if source.startswith("geoms") else source
    yield from model_check.constraint_sources(model)
    yield from _actuator_nonlinearities(model)
    if model.opt.density > 0 or model.opt.viscosity > 0:
        yield "the medium's density or viscosity adds fluid forces"


def _actuator_nonlinearities(model: mujoco.MjModel):
    """The actuators ``nonlinearity`` refuses: not on a joint, a nonlinear gain or bias, muscle
    dynamics or a clamped activation."""
    affine = (int(mujoco.mjtBias.mjBIAS_NONE), int(mujoco.mjtBias.mjBIAS_AFFINE))
    for i in range(model.nu):
        actuator = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"#{i}"
        if int(model.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            yield f"actuator {actuator!r} does not act on a joint"
        if int(model.actuator_gaintype[i]) != int(mujoco.mjtGain.mjGAIN_FIXED) or (
            int(model.actuator_biastype[i]) not in affine
        ):
            yield f"actuator {actuator!r} has a nonlinear gain or bias"
        if int(model.actuator_dyntype[i]) == int(mujoco.mjtDyn.mjDYN_MUSCLE) or bool(
            model.actuator_actlimited[i]
        ):
            yield f"actuator {actuator!r} has nonlinear activation dynamics"


def lqr_qp(task: Task, *, linearity_tol: float = 1e-3, seed: int = 0) -> LqrQp:
    """Build the stacked QP from rollouts of the task (appendix, "LQR Details").

    ``b`` is the free response (u = 0) and column i of M the response to a unit control in
    coordinate i, each a C MuJoCo rollout of the task's model (``state_responses``: the
    simulator MJX reproduces, in float64, in milliseconds; the MJX rollout's cost equals the QP
    objective, tests/test_qp.py). Raises ``TaskError`` if the task's dynamics are not linear
    (checked on random controls, to ``linearity_tol`` relative) or it has a custom cost. A task
    with ``[randomize]`` gets the QP of its nominal model.
    """
    if not task.is_quadratic:
        raise TaskError(
            "lqr_qp needs the task's quadratic cost; this task has a custom cost function or named "
            "cost terms"
        )
    if task.obstacles is not None:
        raise TaskError(
            "lqr_qp handles box and state-bound constraints only; this task has obstacles"
        )
    reason = nonlinearity(task.mj_model)
    if reason is not None:
        raise TaskError(
            f"lqr_qp needs linear dynamics, and {task.name}'s are not proven linear: {reason}; "
            "the QP reference applies to the double integrator and other linear scenes"
        )
    T, nu = task.horizon, task.nu
    m = T * nu
    rng = np.random.default_rng(seed)
    probes = rng.uniform(-1.0, 1.0, (4, m))
    batch = np.concatenate([np.zeros((1, m)), np.eye(m), probes]).reshape(-1, T, nu)
    with quiet_mujoco_warnings() as warnings:
        states = state_responses(task, batch).reshape(len(batch), -1)
    if warnings:
        raise TaskError(
            f"lqr_qp: C MuJoCo's rollouts of {task.name} diverge "
            f"({' '.join(warnings[0].split())}); the QP reference needs a stable simulation"
        )
    b = states[0]
    M = (states[1 : m + 1] - b).T
    predicted = probes @ M.T + b
    error = np.max(np.abs(predicted - states[m + 1 :]))
    if not np.isfinite(error) or error > linearity_tol * max(1.0, np.max(np.abs(states))):
        raise TaskError(
            f"lqr_qp needs linear dynamics, but {task.name} deviates from x = M u + b by "
            f"{error:.3g}; "
            "the QP reference applies to the double integrator and other linear scenes"
        )
    nq, nv = task.mj_model.nq, task.mj_model.nv
    per_step_target = np.concatenate([task.qpos_target, task.qvel_target])
    per_step_weight = np.concatenate([task.qpos_weight, task.qvel_weight])
    weight = np.tile(per_step_weight, T)
    weight[-(nq + nv) :] += np.concatenate([task.terminal_qpos_weight, task.terminal_qvel_weight])
    target = np.tile(per_step_target, T)
    R = np.tile(task.control_weight, T)
    offset = b - target
    Q = 2.0 * (M.T @ (weight[:, None] * M) + np.diag(R))
    c = 2.0 * M.T @ (weight * offset)
    constant = float(offset @ (weight * offset))
    if task.control_bounds == "reject":
        lower, upper = np.tile(task.ctrl_lower, T), np.tile(task.ctrl_upper, T)
    else:
        lower, upper = np.full(m, -np.inf), np.full(m, np.inf)
    state_lower = np.tile(np.concatenate([task.qpos_lower, task.qvel_lower]), T)
    state_upper = np.tile(np.concatenate([task.qpos_upper, task.qvel_upper]), T)
    return LqrQp(M, b, 0.5 * (Q + Q.T), c, constant, lower, upper, state_lower, state_upper, T, nu)


def _constraints(qp: LqrQp, u):
    """The CVXPY constraints of the QP (control box, state bounds through x = M u + b) on ``u``
    (m,)."""
    constraints = []
    for bound, sign in ((qp.lower, 1), (qp.upper, -1)):
        finite = np.isfinite(bound)
        if finite.any():
            constraints.append(sign * (u[finite] - bound[finite]) >= 0)
    x = qp.M @ u + qp.b
    for bound, sign in ((qp.state_lower, 1), (qp.state_upper, -1)):
        finite = np.flatnonzero(np.isfinite(bound))
        if finite.size:
            constraints.append(sign * (x[finite] - bound[finite]) >= 0)
    return constraints


def solve_qp(qp: LqrQp) -> tuple[np.ndarray, float]:
    """The exact constrained optimum ``(u* (T, nu), f*)`` with CVXPY (the ``qp`` extra); f*
    includes the constant."""
    cp = _cvxpy()

    u = cp.Variable(qp.Q.shape[0])
    objective = cp.Minimize(0.5 * cp.quad_form(u, cp.psd_wrap(qp.Q)) + qp.c @ u)
    problem = cp.Problem(objective, _constraints(qp, u))
    problem.solve(solver=cp.CLARABEL)
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"CVXPY could not solve the LQR QP: status {problem.status}")
    u_star = np.asarray(u.value, np.float64)
    return u_star.reshape(qp.horizon, qp.nu), qp.objective(u_star)


class FeasibleSetProjection:
    """Euclidean projection onto the QP's polytope C, as a parametrised CVXPY problem.

    Built once (CVXPY's DPP caches the canonicalisation), so each projection is one solver call.
    """

    def __init__(self, qp: LqrQp):
        """The projection problem, parametrised by the point to project."""
        cp = _cvxpy()

        self._point = cp.Parameter(qp.Q.shape[0])
        self._u = cp.Variable(qp.Q.shape[0])
        self._problem = cp.Problem(
            cp.Minimize(cp.sum_squares(self._u - self._point)), _constraints(qp, self._u)
        )
        self._shape = (qp.horizon, qp.nu)

    def __call__(self, u) -> np.ndarray:
        """The Euclidean projection of u (T, nu) onto C, (T, nu)."""
        cp = _cvxpy()

        self._point.value = np.asarray(u, np.float64).reshape(-1)
        self._problem.solve(solver=cp.CLARABEL)
        return np.asarray(self._u.value, np.float64).reshape(self._shape)


def finite_difference_descent(
    cost: Callable[[np.ndarray], np.ndarray],
    project: Callable[[np.ndarray], np.ndarray],
    u0: np.ndarray,
    *,
    iterations: int,
    num_samples: int = 1000,
    perturbation: float = 1e-3,
    step: float = 1e-3,
    seed: int = 0,
    callback: Callable[[int, np.ndarray], None] | None = None,
) -> np.ndarray:
    """Projected gradient descent with a Gaussian finite-difference gradient (appendix baseline).

    ``g = 1/N sum_j (f(u + delta eps_j) - f(u)) eps_j / delta``, ``eps_j ~ N(0, I)``, then
    ``u <- Proj_C(u - step g)``. ``cost`` maps a batch (B, T, nu) to costs (B,); the current
    point rides along as the last row. Returns the final u (T, nu).
    """
    rng = np.random.default_rng(seed)
    u = np.asarray(u0, np.float64)
    for k in range(iterations):
        eps = rng.standard_normal((num_samples, *u.shape))
        values = np.asarray(cost(np.concatenate([u + perturbation * eps, u[None]])), np.float64)
        grad = np.tensordot((values[:-1] - values[-1]) / perturbation, eps, axes=1) / num_samples
        u = project(u - step * grad)
        if callback is not None:
            callback(k, u)
    return u


def _cvxpy():
    """CVXPY, or a ``MissingExtraError`` naming the ``qp`` extra."""
    return require_extra("cvxpy", "qp", "the QP reference (mjx_mppi.baselines)")
