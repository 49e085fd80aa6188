"""Monte Carlo estimates of the free energy and its gradient from weighted samples.

The weight of a sample is ``w(u) = exp(-f0(u)/tau) 1_C(u)`` (eq. weight_sample); everything is
computed in the log domain with a max-shift, so an infeasible sample has weight exactly zero
and no cost, however large, overflows. When no sample is feasible the normalised weights are
all zero (not NaN) and the free energy is +inf; the planner then skips its update.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def log_weights(cost, feasible, temperature):
    """``log w_j = -f0(u_j)/tau`` for feasible samples, ``-inf`` otherwise. (N,) -> (N,)."""
    return jnp.where(feasible, -cost / temperature, -jnp.inf)


def free_energy(log_w, temperature):
    """``F_hat = -tau (logsumexp(log w) - log N)``, the estimate of eq. (reduced_theta).

    +inf when every sample is infeasible.
    """
    num_samples = log_w.shape[0]
    return -temperature * (jax.nn.logsumexp(log_w) - jnp.log(num_samples))


def normalized_weights(log_w):
    """Self-normalised weights ``wbar_j = w_j / sum_r w_r`` (eq. pgd_weights), (N,) -> (N,).

    Sums to 1 when some sample is feasible; all zeros when none is.
    """
    shift = jnp.max(log_w)
    any_feasible = jnp.isfinite(shift)
    unnormalized = jnp.exp(log_w - jnp.where(any_feasible, shift, 0.0))
    total = jnp.sum(unnormalized)
    return jnp.where(any_feasible, unnormalized / jnp.where(any_feasible, total, 1.0), 0.0)


def effective_sample_size(weights):
    """Kish's ESS ``1 / sum_j wbar_j^2``; 0 when no sample is feasible."""
    sum_sq = jnp.sum(weights**2)
    return jnp.where(sum_sq > 0, 1.0 / jnp.where(sum_sq > 0, sum_sq, 1.0), 0.0)


def acceptance_rate(feasible):
    """Fraction of samples inside the feasible set C."""
    return jnp.mean(feasible.astype(jnp.result_type(float)))


def gradient(weights, scores, temperature):
    """``grad F_hat = -tau sum_j wbar_j score(u_j)`` (eq. grad_F_theta_2, self-normalised).

    ``scores`` is a pytree whose leaves have a leading sample axis N; the result has the
    structure of one score.
    """
    return jax.tree.map(lambda s: -temperature * jnp.tensordot(weights, s, axes=1), scores)


def tilted_mean(weights, samples):
    """``E_rho_hat[u] = sum_j wbar_j u_j`` for samples (N, ...) -> (...)."""
    return jnp.tensordot(weights, samples, axes=1)


def tilted_covariance(weights, samples):
    """Weighted covariance of the flattened samples, the estimate of ``Cov_rho(u)``.

    (N, ...) samples -> (m, m) with m the size of one sample. Zero if no sample is feasible.
    """
    flat = samples.reshape(samples.shape[0], -1)
    centred = flat - tilted_mean(weights, flat)
    return (centred * weights[:, None]).T @ centred


def preconditioned_norm(grad, direction):
    """``||grad F||_P = sqrt(grad^T P grad)`` from ``grad`` and ``direction = P grad`` (pytrees of
    the same structure), Theorem 1's stationarity measure; the stopping rule compares it with
    the tolerance. Clamped at 0 against rounding."""
    inner = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(direction)))
    return jnp.sqrt(jnp.maximum(inner, 0.0))
