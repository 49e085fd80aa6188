"""The sigma range of the rules that learn sigma (``CovarianceAdaptation``, ``CEM``)."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core._learned_sigma import DiagonalGaussianFamily
from mjx_mppi.core.algorithms._base import Algorithm, check_spread


@dataclasses.dataclass(frozen=True)
class LearnedSigma(Algorithm):
    """sigma_min, sigma_max: the range of the learned sigma (scalars or one per step and
    actuator; None: ``SIGMA_MIN_FACTOR`` and ``SIGMA_MAX_FACTOR`` times ``sigma``, 0.1 and 10)."""

    family_method: ClassVar[str] = "project"  # the method a family must have for the rule

    sigma_min: Any = None
    sigma_max: Any = None

    def check_sigma_range(self) -> None:
        """Each given bound is finite and > 0."""
        for name in ("sigma_min", "sigma_max"):
            if getattr(self, name) is not None:
                check_spread(name, getattr(self, name))

    def make_family(self, sigma, steps: int, nu: int, antithetic: bool) -> DiagonalGaussianFamily:
        """The Gaussian with learned diagonal sigma over (steps, nu), starting at ``sigma``."""
        return DiagonalGaussianFamily.make(
            sigma, steps, nu, self.sigma_min, self.sigma_max, antithetic
        )

    def check_family(self, family) -> None:
        """The family must learn sigma (have the rule's ``family_method``)."""
        if not hasattr(family, self.family_method):
            raise HyperparameterError(
                f"algorithm={self.name!r} needs a family with a '{self.family_method}' method "
                "(learned sigma, e.g. "
                f"DiagonalGaussianFamily); {type(family).__name__} has none: pass no family or use "
                "algorithm='mppi'"
            )
