"""Covariance adaptation: the paper's step on the Gaussian with learned diagonal sigma.

theta = (mu, log sigma) (``DiagonalGaussianFamily``); the preconditioner is the inverse Fisher
over tau (the natural gradient), so the mean moves as in MPPI and ``log sigma`` by
``eta / 2 (sum_j wbar_j (u_j - mu)^2 / sigma^2 - 1)``, then is projected onto
``[sigma_min, sigma_max]`` (docs/algorithms.md derives the fixed point).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mjx_mppi.core.algorithms._base import Batch, RuleStep
from mjx_mppi.core.algorithms._learned import LearnedSigma
from mjx_mppi.core.algorithms._mppi import GradientStep, preconditioned_step


@dataclasses.dataclass(frozen=True)
class CovarianceAdaptation(GradientStep, LearnedSigma):
    """The preconditioned step on theta = (mu, log sigma), sigma kept in [sigma_min, sigma_max].

    Fields: temperature, sigma (the start), step_size (``"mppi"``, ``"fixed"`` or ``"adaptive"``:
    L_Sigma's closed forms hold for a fixed Sigma), eta, the adaptive bounds, sigma_min and
    sigma_max (``LearnedSigma``).
    """

    name = "cov-adapt"
    step_size_policies = ("mppi", "fixed", "adaptive")
    family_method = "project"

    def __post_init__(self):
        """Validate the step options and the sigma range."""
        GradientStep.__post_init__(self)
        self.check_sigma_range()

    def update(self, theta, family, batch: Batch, hyper: Any) -> RuleStep:
        """The natural-gradient step, then the projection onto the sigma box."""
        step_size = self.iteration_step(hyper, batch)
        stepped, grad_norm = preconditioned_step(
            family, theta, batch.samples, batch.gibbs, hyper.temperature, step_size
        )
        return RuleStep(family.project(stepped), batch.gibbs, grad_norm, step_size)
