"""Step sizes from the paper's smoothness constant L_Sigma (Theorem 2 and the appendix).

Theorem 1 gives descent of the free energy for ``0 < eta < 2 / L_Sigma`` with
``L_Sigma = sup || I - Sigma^-1/2 Cov_rho(u) Sigma^-1/2 ||`` (eq. L_sigma_def). The constant
policies (``STEP_SIZE_POLICIES``, an algorithm's ``step_size`` field: ``MPPI`` and
``CovarianceAdaptation``) are computed here once per planner, on the host (``StepRules``):

- ``mppi``: eta = 1.
- ``fixed``: eta = the algorithm's ``eta``.
- ``lipschitz``: eta = 1 / L_Sigma, ``L_Sigma = 1 - tau / (tau + lambda_max(S^1/2 Q S^1/2))`` with
  S = Sigma and Q the Hessian of the cost through the rollout at the initial mean (appendix;
  exact when the cost is quadratic in u, a local value otherwise).
- ``diameter``: eta = 1 / max(1, D^2/4 - 1), Theorem 2's bound with D the Sigma^-1 diameter of
  the control box (which contains C).

With spline knots (``mjx_mppi.core._splines``, u = B k) both are measured on the knots, the decision
variable: ``Q_k = B~^T Q B~`` (``B~ = B kron I_nu``, exact for a quadratic cost, since
``f0(B k)`` is quadratic in k with that Hessian) and D the diameter of the knot box that
contains ``C_k = {k : B k in C}`` (the control box at every knot).

``adaptive`` (beyond the paper) is per iteration inside the update: eta = 1 / L_hat with
``L_hat = curvature_estimate(...)`` from the weighted samples, clipped to
``[adaptive_min_step, adaptive_max_step]``.

``CEM`` steps by its smoothing instead, ``PredictiveSampling`` by the unit jump to its best
candidate.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core import _free_energy as fe
from mjx_mppi.core._splines import ControlMap, make_control_map
from mjx_mppi.tasks import _terms as terms
from mjx_mppi.tasks._task import Task


def lipschitz_constant(hessian, sigma_sq, temperature):
    """``L_Sigma = 1 - tau / (tau + lambda_max(S^1/2 Q S^1/2))`` for a quadratic cost (appendix).

    hessian (m, m) is Q, the cost Hessian; sigma_sq (m,) the diagonal of Sigma. For
    ``Sigma = sigma^2 I`` this is the paper's ``1 - tau / (tau + sigma^2 lambda_max(Q))``.
    """
    root = jnp.sqrt(sigma_sq)
    lam = jnp.linalg.eigvalsh(root[:, None] * hessian * root[None, :])[-1]
    return 1.0 - temperature / (temperature + lam)


def diameter_lipschitz_bound(lower, upper, sigma_sq):
    """Theorem 2: ``L_Sigma <= max(1, D^2/4 - 1)`` with D the Sigma^-1 diameter of the box.

    lower, upper, sigma_sq: (m,) box corners and diagonal of Sigma.
    """
    diameter_sq = float(np.sum((np.asarray(upper) - np.asarray(lower)) ** 2 / np.asarray(sigma_sq)))
    return max(1.0, diameter_sq / 4.0 - 1.0)


def curvature_estimate(weights, samples, sigma_sq):
    """``L_hat = ||I - Sigma^-1/2 Cov_hat Sigma^-1/2||`` from the tilted covariance estimate.

    weights (N,), samples (N, T, nu), sigma_sq (T, nu) -> ().
    """
    whitened = (samples / jnp.sqrt(sigma_sq)).reshape(samples.shape[0], -1)
    eig = jnp.linalg.eigvalsh(fe.tilted_covariance(weights, whitened))
    return jnp.maximum(jnp.abs(1.0 - eig[0]), jnp.abs(1.0 - eig[-1]))


def cost_hessian(task: Task, rollout, mean=None) -> np.ndarray:
    """Hessian (m, m) of the cost in the flattened controls at ``mean`` (T, nu), default zeros,
    for the task's default parameters (a weight changed at run time leaves L_Sigma as it was).

    Central second differences of the batched ``rollout`` ((N, T, nu), qpos0, qvel0, params ->
    Rollout),
    ``Q_ij = [f(u+h_i e_i+h_j e_j) - f(u+h_i e_i-h_j e_j) - f(u-h_i e_i+h_j e_j) + f(u-h_i e_i-h_j
    e_j)] / (4 h_i h_j)``,
    exact (up to rounding) for a cost quadratic in u at any step h, a local average otherwise.
    One batched rollout of 4 m^2 sequences: far cheaper to compile than differentiating
    through the MJX step.
    """
    m = task.num_decisions
    mean = np.zeros(m) if mean is None else np.asarray(mean, np.float64).reshape(-1)
    width = np.tile(task.ctrl_upper - task.ctrl_lower, task.horizon)
    # Stay inside the control box (clip mode would otherwise flatten the cost).
    h = np.where(np.isfinite(width), np.minimum(1.0, 0.25 * width), 1.0)
    eye = np.eye(m) * h
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], np.float64)
    offsets = (
        signs[:, 0, None, None, None] * eye[None, :, None, :]
        + signs[:, 1, None, None, None] * eye[None, None, :, :]
    )
    batch = (mean + offsets).reshape(-1, task.horizon, task.nu)
    params = terms.cast_params(task.params, jnp.result_type(float))
    f = np.asarray(rollout(batch, task.qpos0, task.qvel0, params).cost, np.float64).reshape(4, m, m)
    hessian = (f[0] - f[1] - f[2] + f[3]) / (4.0 * h[:, None] * h[None, :])
    return 0.5 * (hessian + hessian.T)


def check_policy(policy: str, task: Task) -> None:
    """Refuse a policy the task cannot support, before anything is compiled."""
    if policy == "diameter":
        bounded = np.isfinite(task.ctrl_lower).all() and np.isfinite(task.ctrl_upper).all()
        if task.control_bounds != "reject" or not bounded:
            raise HyperparameterError(
                "step_size='diameter' needs a bounded feasible set: finite ctrlrange on every "
                "decision "
                "actuator and bounds.controls = 'reject'; use 'lipschitz', 'adaptive' or 'mppi'"
            )


class StepRules:
    """The constant policies evaluated for one planner, on the host: its task, the diagonal
    sigma_sq (K, nu) of the family's own sampling covariance on the decision steps (K knots of
    ``control_map``, per-step K = T; the metric of L_Sigma, not the algorithm's ``sigma``, which
    a custom family need not use), its batched ``rollout`` and ``mean`` (T, nu), the controls at
    which the Hessian is taken (default zeros)."""

    def __init__(
        self, task: Task, sigma_sq, rollout, control_map: ControlMap | None = None, mean=None
    ):
        """Keep what the rules read; nothing is computed until a policy asks."""
        self.task, self.rollout, self.mean = task, rollout, mean
        self.control_map = control_map or make_control_map("zero", None, task.horizon)
        self.sigma_sq = np.asarray(sigma_sq, np.float64).reshape(-1)

    def policy(self, policy: str, eta: float, temperature: float) -> tuple[float, float | None]:
        """``(eta, L_Sigma or None)`` of ``policy`` (``STEP_SIZE_POLICIES``; ``adaptive`` gets 1
        here, its step is per iteration)."""
        task, control_map = self.task, self.control_map
        if policy == "fixed":
            return float(eta), None
        if policy == "lipschitz":
            hessian = control_map.knot_hessian(
                cost_hessian(task, self.rollout, self.mean), task.nu
            )  # Q_k = B~^T Q B~
            if not np.isfinite(hessian).all() or np.linalg.eigvalsh(hessian)[-1] <= 0:
                raise HyperparameterError(
                    "step_size='lipschitz' needs a cost with finite, positive curvature in u at "
                    "the initial "
                    "mean; use 'adaptive', 'fixed' or 'mppi' for this task"
                )
            lipschitz = float(lipschitz_constant(hessian, self.sigma_sq, temperature))
            return 1.0 / lipschitz, lipschitz
        if policy == "diameter":
            lipschitz = diameter_lipschitz_bound(
                *control_map.knot_box(task.ctrl_lower, task.ctrl_upper), self.sigma_sq
            )
            return 1.0 / lipschitz, lipschitz
        return 1.0, None
