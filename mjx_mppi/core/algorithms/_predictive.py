"""Predictive sampling (Howell et al. 2022, as hydrax defines it): the mean jumps to the best.

The mean moves to the cheapest feasible candidate, the samples and the mean itself (kept when
no sample is cheaper); sigma stays fixed. In the paper's terms: one-hot weights and a unit step
(the ``tau -> 0`` limit of MPPI); ``grad_norm`` is 0 when the mean is kept.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from mjx_mppi.core import _families as families
from mjx_mppi.core.algorithms._base import Algorithm, Batch, RuleStep
from mjx_mppi.core.algorithms._mppi import preconditioned_step


def best_weights(cost, feasible):
    """One-hot weights on the cheapest feasible sample; all zero when none is feasible. (N,) ->
    (N,)."""
    masked = jnp.where(feasible, cost, jnp.inf)
    best = jnp.zeros(masked.shape, cost.dtype).at[jnp.argmin(masked)].set(1.0)
    return jnp.where(jnp.any(feasible), best, 0.0)


@dataclasses.dataclass(frozen=True)
class PredictiveSampling(Algorithm):
    """The mean jumps to the cheapest feasible candidate. Fields: temperature (the free-energy
    diagnostic's only) and sigma (fixed)."""

    name = "predictive"

    def make_family(self, sigma, steps: int, nu: int, antithetic: bool):
        """The fixed-covariance Gaussian at ``sigma``."""
        return families.GaussianFamily.make(sigma, steps, nu, antithetic)

    def update(self, theta, family, batch: Batch, hyper: Any) -> RuleStep:
        """The unit step onto the best sample, or theta kept when the mean is no worse."""
        weights = best_weights(batch.cost, batch.feasible)
        best = jnp.min(jnp.where(batch.feasible, batch.cost, jnp.inf))
        keep_mean = batch.mean_feasible & (batch.mean_cost <= best)
        stepped, grad_norm = preconditioned_step(
            family, theta, batch.samples, weights, hyper.temperature, hyper.step_size
        )
        stepped = jax.tree.map(lambda old, new: jnp.where(keep_mean, old, new), theta, stepped)
        return RuleStep(stepped, weights, jnp.where(keep_mean, 0.0, grad_norm), hyper.step_size)
