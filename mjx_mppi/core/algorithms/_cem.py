"""The cross-entropy method: uniform weights on the elites, mean and variance refit to them.

The elites are the ``num_elites`` cheapest feasible samples (an infeasible sample is never an
elite); ``DiagonalGaussianFamily.refit`` moves mean and variance towards their moments,
smoothed by ``smoothing`` (the step size of this rule).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core.algorithms._base import Batch, RuleStep
from mjx_mppi.core.algorithms._learned import LearnedSigma
from mjx_mppi.core.algorithms._mppi import preconditioned_step


def num_elites(elite_fraction: float, num_samples: int) -> int:
    """CEM's elite count: ``elite_fraction`` of N, rounded, at least 1."""
    return max(1, round(elite_fraction * num_samples))


def elite_weights(cost, feasible, count: int):
    """Uniform weights on the ``count`` cheapest feasible samples (fewer if fewer are feasible),
    zero elsewhere; all zero when none is feasible. cost, feasible (N,) -> (N,)."""
    masked = jnp.where(feasible, cost, jnp.inf)
    _, cheapest = jax.lax.top_k(-masked, count)
    elite = jnp.zeros(masked.shape, bool).at[cheapest].set(True) & feasible
    total = jnp.sum(elite)
    return jnp.where(elite, 1.0 / jnp.maximum(total, 1), 0.0).astype(cost.dtype)


@dataclasses.dataclass(frozen=True)
class CEM(LearnedSigma):
    """Refit mean and variance to the elites (``theta <- (1 - a) theta + a refit``).

    Fields: temperature (the free-energy diagnostic's only), sigma (the start), elite_fraction:
    the elites, this fraction of N (rounded, at least 1), in (0, 1]; smoothing: a in (0, 1];
    sigma_min, sigma_max (``LearnedSigma``). The step size is ``smoothing``.
    """

    name = "cem"
    family_method = "refit"

    elite_fraction: float = 0.1
    smoothing: float = 0.9

    def __post_init__(self):
        """Validate the elite fraction, the smoothing and the sigma range."""
        super().__post_init__()
        for name in ("elite_fraction", "smoothing"):
            if validate.finite(name, getattr(self, name), positive=True) > 1:
                raise HyperparameterError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        self.check_sigma_range()

    def constant_step(self, rules) -> tuple[float, float | None]:
        """The step is the smoothing (no L_Sigma: sigma is not fixed)."""
        return float(self.smoothing), None

    def update(self, theta, family, batch: Batch, hyper: Any) -> RuleStep:
        """Elite weights and the smoothed refit; ``grad_norm`` of the elites' direction."""
        weights = elite_weights(
            batch.cost, batch.feasible, num_elites(self.elite_fraction, batch.cost.shape[0])
        )
        _, grad_norm = preconditioned_step(
            family, theta, batch.samples, weights, hyper.temperature, hyper.step_size
        )
        return RuleStep(
            family.refit(theta, weights, batch.samples, hyper.step_size),
            weights,
            grad_norm,
            hyper.step_size,
        )
