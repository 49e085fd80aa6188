"""The paper's update (eq. pgd_sampled): Gibbs weights, then a preconditioned gradient step.

``theta <- theta - eta P grad_F_hat`` with ``grad_F_hat = -tau sum_j wbar_j score(u_j)``
(eq. grad_F_theta_2) and the family's own preconditioner P. For the fixed-covariance Gaussian
with ``P = Sigma / tau`` this is ``mu <- (1 - eta) mu + eta sum_j wbar_j u_j``
(eq. relaxed_mppi_exact); ``eta = 1`` is classical MPPI. Log-MPPI is this rule on the normal
log-normal family (``family="log-mppi"``). The step size comes from the paper's rules
(``mjx_mppi.core._step_size``): the unit step, a fixed eta, ``1 / L_Sigma`` (Theorem 2's
closed form or its diameter bound) or, beyond the paper, ``1 / L_hat`` of each iteration.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core import _families as families
from mjx_mppi.core import _free_energy as fe
from mjx_mppi.core import _step_size as steps
from mjx_mppi.core._config import FAMILIES, STEP_SIZE_POLICIES
from mjx_mppi.core.algorithms._base import Algorithm, Batch, RuleStep, check_step_policy


class AdaptiveStep(NamedTuple):
    """The bounds of the ``adaptive`` policy's ``1 / L_hat``, as arrays in the state."""

    min_step: jax.Array
    max_step: jax.Array


def preconditioned_step(family, theta, samples, weights, temperature, step_size):
    """``(theta - eta P g, ||g||_P)`` with ``g = -tau sum_j w_j score(u_j)`` for samples
    (N, K, nu) and weights (N,) (eq. pgd_sampled; ``||g||_P``, Theorem 1's stationarity measure)."""
    grad = fe.gradient(weights, family.score(theta, samples), temperature)
    direction = family.precondition(theta, grad, temperature)  # P grad
    grad_norm = fe.preconditioned_norm(grad, direction)
    stepped = jax.tree.map(lambda t, d: t - step_size * d, theta, direction)  # eq. (pgd_sampled)
    return stepped, grad_norm


@dataclasses.dataclass(frozen=True)
class GradientStep(Algorithm):
    """The step-size options of the preconditioned-step rules (``MPPI``, ``CovarianceAdaptation``).

    step_size: the policy, one of the rule's ``step_size_policies`` (``mjx_mppi.core._step_size``):
    ``"mppi"`` (eta = 1), ``"fixed"`` (``eta``), ``"lipschitz"`` (1 / L_Sigma), ``"diameter"``
    (Theorem 2's bound) or ``"adaptive"`` (1 / L_hat each iteration, beyond the paper).
    eta: the step of ``step_size="fixed"``.
    adaptive_min_step, adaptive_max_step: the range ``adaptive`` clips ``1 / L_hat`` to.
    """

    step_size: str = "mppi"
    eta: float = 1.0
    adaptive_min_step: float = 0.1
    adaptive_max_step: float = 20.0

    def __post_init__(self):
        """Validate the step-size options too."""
        super().__post_init__()
        check_step_policy(self, self.step_size)
        for name in ("eta", "adaptive_min_step", "adaptive_max_step"):
            validate.finite(name, getattr(self, name), positive=True)
        if self.adaptive_min_step > self.adaptive_max_step:
            raise HyperparameterError(
                f"adaptive_min_step ({self.adaptive_min_step}) must not exceed adaptive_max_step "
                f"({self.adaptive_max_step})"
            )

    @property
    def step_policy(self) -> str:
        """The ``step_size`` option."""
        return self.step_size

    @property
    def needs_curvature(self) -> bool:
        """The ``adaptive`` policy reads ``L_hat`` every iteration."""
        return self.step_size == "adaptive"

    def check_task(self, task) -> None:
        """``diameter`` needs a bounded feasible set."""
        steps.check_policy(self.step_size, task)

    def constant_step(self, rules) -> tuple[float, float | None]:
        """The policy's eta (and L_Sigma) from ``rules`` (``_step_size.StepRules``)."""
        return rules.policy(self.step_size, self.eta, self.temperature)

    def hyperparams(self, dtype) -> AdaptiveStep:
        """The adaptive bounds as arrays (sweepable)."""
        return AdaptiveStep(
            jnp.asarray(self.adaptive_min_step, dtype), jnp.asarray(self.adaptive_max_step, dtype)
        )

    def iteration_step(self, hyper, batch: Batch):
        """This iteration's eta: ``1 / L_hat`` clipped for ``adaptive``, else the state's."""
        if self.step_size == "adaptive":
            return jnp.clip(
                1.0 / batch.lipschitz_estimate, hyper.rule.min_step, hyper.rule.max_step
            )
        return hyper.step_size


@dataclasses.dataclass(frozen=True)
class MPPI(GradientStep):
    """Multi-step MPPI as preconditioned gradient descent on the free energy (the paper).

    The fields of ``Algorithm`` (temperature, sigma) and ``GradientStep`` (step_size, eta,
    adaptive bounds), and family: the sampling family, one of ``FAMILIES``: ``"gaussian"`` (the
    paper's fixed covariance sigma^2, default) or ``"log-mppi"`` (Log-MPPI's normal log-normal
    noise of the same variance, ``LogNormalMixtureFamily.with_variance``). A family object given
    to the planner replaces it.
    """

    name = "mppi"
    step_size_policies = STEP_SIZE_POLICIES

    family: str = "gaussian"

    def __post_init__(self):
        """Validate the family's name too."""
        super().__post_init__()
        validate.one_of("family", self.family, FAMILIES)

    @property
    def family_name(self) -> str:
        """The ``family`` option."""
        return self.family

    def make_family(self, sigma, steps: int, nu: int, antithetic: bool):
        """The family ``family`` names over (steps, nu), at ``sigma``."""
        return families.by_name(self.family, sigma, steps, nu, antithetic)

    def update(self, theta, family, batch: Batch, hyper: Any) -> RuleStep:
        """The preconditioned step along the Gibbs weights (eq. pgd_sampled)."""
        step_size = self.iteration_step(hyper, batch)
        stepped, grad_norm = preconditioned_step(
            family, theta, batch.samples, batch.gibbs, hyper.temperature, step_size
        )
        return RuleStep(stepped, batch.gibbs, grad_norm, step_size)
