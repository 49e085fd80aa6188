"""Update rules: how one iteration's weighted samples move the family's parameters.

Every rule is "weights on the samples, then a step of theta", through the family's own
interface (``score``, ``precondition``, ``project``, ``refit``), so the planner's diagnostics,
stopping rule, plan choice and recordings are the same code for all of them
(``PlannerConfig.algorithm``; docs/algorithms.md writes each out):

- ``mppi`` (the paper): Gibbs weights ``wbar_j ∝ exp(-f0(u_j)/tau) 1_C(u_j)`` (eq. pgd_weights)
  and the preconditioned step ``theta <- theta - eta P grad_F_hat`` (eq. pgd_sampled) of the
  family ``PlannerConfig.family`` names.
- ``cov-adapt``: the same rule on ``AdaptiveGaussianFamily`` (theta = (mu, log sigma), P the
  inverse Fisher over tau), projected onto ``[sigma_min, sigma_max]``.
- ``cem``: uniform weights on the elites, the ``num_elites`` cheapest feasible samples (an
  infeasible sample is never an elite), and ``AdaptiveGaussianFamily.refit``: mean and variance
  refit to the elites, smoothed by ``PlannerConfig.smoothing`` (the step size of this rule).
- ``predictive`` (predictive sampling, Howell et al. 2022, as hydrax defines it): the mean moves
  to the cheapest feasible candidate, the samples and the mean itself (kept when no sample is
  cheaper); sigma stays fixed. In the paper's terms, one-hot weights and a unit step (the
  ``tau -> 0`` limit of MPPI).

The free-energy estimate ``F_hat`` is a property of theta and tau, not of the rule: it is
reported with the Gibbs weights for every rule (for ``cem`` and ``predictive``, tau is then only
the diagnostic's). ``grad_norm`` is ``||g||_P`` of the direction the rule steps along,
``g = -tau sum_j w_j score(u_j)`` with the rule's weights: the paper's stationarity measure for
``mppi`` and ``cov-adapt``; for ``predictive`` it is 0 when the mean is kept.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_mppi import families
from mjx_mppi import free_energy as fe
from mjx_mppi.adaptive import AdaptiveGaussianFamily
from mjx_mppi.config import PlannerConfig
from mjx_mppi.errors import HyperparameterError

# The rules whose family learns sigma (AdaptiveGaussianFamily).
ADAPTIVE_ALGORITHMS = ("cov-adapt", "cem")


def family_for(config: PlannerConfig, sigma, horizon: int, nu: int):
    """The family ``config.algorithm`` runs on: ``AdaptiveGaussianFamily`` starting at ``sigma``
    for ``cov-adapt`` and ``cem``, else the family ``config.family`` names."""
    if config.algorithm in ADAPTIVE_ALGORITHMS:
        return AdaptiveGaussianFamily.make(sigma, horizon, nu, config.sigma_min, config.sigma_max, config.antithetic)
    return families.by_name(config.family, sigma, horizon, nu, config.antithetic)


def check_family(config: PlannerConfig, family) -> None:
    """Refuse a family the rule cannot step (``HyperparameterError``), before any compile."""
    needs = {"cem": "refit", "cov-adapt": "project"}.get(config.algorithm)
    if needs is not None and not hasattr(family, needs):
        raise HyperparameterError(
            f"algorithm={config.algorithm!r} needs a family with a '{needs}' method (learned sigma, e.g. "
            f"AdaptiveGaussianFamily); {type(family).__name__} has none: pass no family or use algorithm='mppi'"
        )


def num_elites(config: PlannerConfig) -> int:
    """CEM's elite count: ``elite_fraction`` of N, rounded, at least 1."""
    return max(1, round(config.elite_fraction * config.num_samples))


def elite_weights(cost, feasible, count: int):
    """Uniform weights on the ``count`` cheapest feasible samples (fewer if fewer are feasible),
    zero elsewhere; all zero when none is feasible. cost, feasible (N,) -> (N,)."""
    masked = jnp.where(feasible, cost, jnp.inf)
    _, cheapest = jax.lax.top_k(-masked, count)
    elite = jnp.zeros(masked.shape, bool).at[cheapest].set(True) & feasible
    total = jnp.sum(elite)
    return jnp.where(elite, 1.0 / jnp.maximum(total, 1), 0.0).astype(cost.dtype)


def best_weights(cost, feasible):
    """One-hot weights on the cheapest feasible sample; all zero when none is feasible. (N,) -> (N,)."""
    masked = jnp.where(feasible, cost, jnp.inf)
    best = jnp.zeros(masked.shape, cost.dtype).at[jnp.argmin(masked)].set(1.0)
    return jnp.where(jnp.any(feasible), best, 0.0)


def rule_weights(algorithm: str, gibbs, cost, feasible, count: int):
    """The weights (N,) the rule puts on the samples: ``gibbs`` (the normalised Gibbs weights)
    for ``mppi`` and ``cov-adapt``, the elites' for ``cem``, the best sample's for ``predictive``."""
    if algorithm == "cem":
        return elite_weights(cost, feasible, count)
    if algorithm == "predictive":
        return best_weights(cost, feasible)
    return gibbs


def step(algorithm: str, family, theta, samples, weights, temperature, step_size, keep_mean):
    """(new theta, grad_norm) of one update from samples (N, T, nu) and the rule's weights (N,).

    ``keep_mean`` (a bool scalar): the current mean is a feasible candidate no worse than the
    best sample; ``predictive`` then keeps theta. The planner still guards the result
    (no feasible sample or a non-finite step keeps the old theta).
    """
    grad = fe.gradient(weights, family.score(theta, samples), temperature)
    direction = family.precondition(theta, grad, temperature)  # P grad
    grad_norm = fe.preconditioned_norm(grad, direction)
    if algorithm == "cem":
        return family.refit(theta, weights, samples, step_size), grad_norm
    stepped = jax.tree.map(lambda t, d: t - step_size * d, theta, direction)  # eq. (pgd_sampled)
    if algorithm == "cov-adapt":
        stepped = family.project(stepped)
    if algorithm == "predictive":
        stepped = jax.tree.map(lambda old, new: jnp.where(keep_mean, old, new), theta, stepped)
        grad_norm = jnp.where(keep_mean, 0.0, grad_norm)
    return stepped, grad_norm
