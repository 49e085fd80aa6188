"""The diagonal Gaussian family with learned sigma, theta = (mu, log sigma) (section 3).

The paper's free energy ``F(theta) = -tau log E_{pi_theta}[w]`` (eq. reduced_theta) is defined
over any parametric family; its experiments fix Sigma. Here the standard deviations are
parameters too, ``pi_theta = N(mu, diag(sigma^2))`` with ``theta = (mu, s)``, ``s = log sigma``,
each (T, nu). Its score (the gradient of ``log pi_theta(u)``) is, per element,

    d/d mu  log pi = (u - mu) / sigma^2
    d/d s   log pi = (u - mu)^2 / sigma^2 - 1

and its Fisher information is block diagonal, ``diag(1/sigma^2)`` for mu and 2 per element
for s. The default preconditioner is the inverse Fisher over tau (the natural gradient):
``P = diag(sigma^2) / tau`` for mu (the paper's ``Sigma / tau``) and ``1 / (2 tau)`` for s, so
the preconditioned step of eq. (pgd_sampled) reads

    mu <- mu + eta sum_j wbar_j (u_j - mu)                         (eq. relaxed_mppi_exact)
    s  <- s  + eta / 2 (sum_j wbar_j (u_j - mu)^2 / sigma^2 - 1)

and is then projected onto the box ``sigma_min <= sigma <= sigma_max`` (``project``; P is
diagonal, so the P-metric projection is a clip per element). The bounds are needed: without
them F has no minimiser in sigma (a Dirac at u* attains the lower bound f*, eq. dist_joint's
collapse), and on an unconstrained quadratic the iteration's fixed point is ``mu = u*``,
``sigma = sigma_min`` (docs/algorithms.md derives it; tests/test_algorithms.py checks it).

``refit`` is the cross-entropy method's moment refit through the same parameters (``CEM``;
``CovarianceAdaptation`` steps with ``score``/``precondition`` and ``project``). Samples are drawn
exactly as ``GaussianFamily`` at the
current sigma draws them, so with the same key the two families give the same samples.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core import _families as families


class GaussianParams(NamedTuple):
    """theta of ``DiagonalGaussianFamily``: the mean (T, nu) and ``log sigma`` (T, nu)."""

    mean: jax.Array
    log_sigma: jax.Array


# Default bounds relative to the initial sigma (an algorithm's sigma_min / sigma_max = None).
SIGMA_MIN_FACTOR, SIGMA_MAX_FACTOR = 0.1, 10.0


def _bound(name: str, value, sigma: np.ndarray) -> np.ndarray:
    """A bound (scalar, (nu,) or (T, nu); validated by the algorithm) broadcast like sigma."""
    try:
        return np.broadcast_to(np.asarray(value, np.float64), sigma.shape)
    except ValueError:
        raise HyperparameterError(
            f"{name} has shape {np.shape(value)}; expected a scalar or one per step and "
            f"actuator, shape {sigma.shape}"
        ) from None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DiagonalGaussianFamily:
    """``N(mu, diag(sigma^2))`` with theta = ``GaussianParams(mu, log sigma)`` (module docstring).

    ``sigma`` (T, nu) is the initial standard deviation ``init`` starts from; ``log_sigma_min``
    and ``log_sigma_max`` (T, nu) the box ``project`` clips ``log sigma`` to. All three are array
    leaves (sweepable); ``antithetic`` is static.
    """

    sigma: jax.Array
    log_sigma_min: jax.Array
    log_sigma_max: jax.Array
    antithetic: bool = dataclasses.field(default=True, metadata=dict(static=True))

    @classmethod
    def make(
        cls, sigma, horizon: int, nu: int, sigma_min=None, sigma_max=None, antithetic: bool = True
    ) -> DiagonalGaussianFamily:
        """The family starting at ``sigma`` (scalar, (nu,) or (T, nu)), kept in [sigma_min,
        sigma_max] (default ``SIGMA_MIN_FACTOR`` and ``SIGMA_MAX_FACTOR`` times sigma); a start
        outside the bounds is a ``HyperparameterError``."""
        start = np.broadcast_to(np.asarray(sigma, np.float64), (horizon, nu))
        low = (
            start * SIGMA_MIN_FACTOR if sigma_min is None else _bound("sigma_min", sigma_min, start)
        )
        high = (
            start * SIGMA_MAX_FACTOR if sigma_max is None else _bound("sigma_max", sigma_max, start)
        )
        if not (0 < low).all() or not (low <= start).all() or not (start <= high).all():
            raise HyperparameterError(
                "sigma_min <= sigma <= sigma_max must hold with sigma_min > 0, got "
                f"sigma_min={sigma_min!r}, "
                f"sigma={sigma!r}, sigma_max={sigma_max!r}; widen the bounds or change sigma"
            )
        dtype = jnp.result_type(float)
        return cls(
            sigma=jnp.asarray(start, dtype),
            log_sigma_min=jnp.asarray(np.log(low), dtype),
            log_sigma_max=jnp.asarray(np.log(high), dtype),
            antithetic=antithetic,
        )

    def init(self, mean):
        """theta = (mean (T, nu), log of the initial sigma)."""
        return GaussianParams(mean=mean, log_sigma=jnp.log(self.sigma).astype(mean.dtype))

    def mean(self, theta):
        """The mean (T, nu) of ``theta``."""
        return theta.mean

    def with_mean(self, theta, mean):
        """``theta`` with its mean replaced by ``mean`` (T, nu), sigma kept (the planner's
        projection into the control box under ``controls = "clip"``)."""
        return theta._replace(mean=mean)

    def sample(self, theta, key, num_samples: int):
        """(N, T, nu) samples ``mu + sigma * eps``, drawn as ``GaussianFamily`` at this sigma."""
        current = families.GaussianFamily(
            sigma=jnp.exp(theta.log_sigma), antithetic=self.antithetic
        )
        return current.sample(theta.mean, key, num_samples)

    def score(self, theta, samples):
        """``grad_theta log pi_theta(u_j)`` for samples (N, T, nu): ``GaussianParams`` of (N, T,
        nu)."""
        offset = samples - theta.mean
        variance = self.covariance(theta)
        return GaussianParams(mean=offset / variance, log_sigma=offset**2 / variance - 1.0)

    def precondition(self, theta, grad, temperature):
        """``P grad`` with P the inverse Fisher over tau: sigma^2 / tau on mu, 1 / (2 tau) on log
        sigma."""
        return GaussianParams(
            mean=self.covariance(theta) / temperature * grad.mean,
            log_sigma=grad.log_sigma / (2.0 * temperature),
        )

    def project(self, theta):
        """theta with ``log sigma`` clipped to [log sigma_min, log sigma_max] (the P-metric
        projection, P being diagonal)."""
        return theta._replace(
            log_sigma=jnp.clip(theta.log_sigma, self.log_sigma_min, self.log_sigma_max)
        )

    def refit(self, theta, weights, samples, smoothing):
        """CEM's smoothed moment refit: with ``m = sum_j w_j u_j`` and ``v = sum_j w_j (u_j - m)^2``
        (weights (N,) summing to 1, samples (N, T, nu)), ``mu <- (1 - a) mu + a m`` and
        ``sigma^2 <- (1 - a) sigma^2 + a v`` for ``a = smoothing``, then ``project``."""
        refit_mean = jnp.tensordot(weights, samples, axes=1)
        refit_variance = jnp.tensordot(weights, (samples - refit_mean) ** 2, axes=1)
        mean = (1.0 - smoothing) * theta.mean + smoothing * refit_mean
        variance = (1.0 - smoothing) * self.covariance(theta) + smoothing * refit_variance
        # A zero variance (one elite, a = 1) is log 0 = -inf, which the projection lifts to
        # sigma_min.
        return self.project(GaussianParams(mean=mean, log_sigma=0.5 * jnp.log(variance)))

    def covariance(self, theta):
        """The diagonal of Sigma, sigma^2 (T, nu)."""
        return jnp.exp(2.0 * theta.log_sigma)

    def shift(self, theta, along=families.shift_sequence):
        """The warm start of mean and log sigma, each (T, nu) -> (T, nu): ``along`` moves a
        sequence one control step on (default: drop the first step, repeat the last; a spline's
        knots: ``controls.ControlMap.shift``, a linear map, applied to log sigma too)."""
        return GaussianParams(mean=along(theta.mean), log_sigma=along(theta.log_sigma))
