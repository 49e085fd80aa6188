"""Sampling families pi_theta over control sequences (the paper's section 3).

A family is a small immutable pytree: its continuous hyperparameters (e.g. ``sigma``) are array
leaves, so they can be swept with ``vmap`` without recompiling; options that set shapes or
control flow (``antithetic``) are static. The planner only uses this interface:

- ``init(mean) -> theta``            parameters from a nominal control sequence (T, nu)
- ``mean(theta) -> (T, nu)``          the nominal control sequence the family is centred on
- ``sample(theta, key, N) -> (N, T, nu)``
- ``score(theta, samples)``          ``grad_theta log pi_theta(u_j)``, leading axis N
- ``precondition(theta, grad, temperature)``  ``P grad`` for the family's default P
- ``covariance(theta) -> (T, nu)``    diagonal of the sampling covariance Sigma, the metric in
  which the smoothness constant ``L_Sigma`` (eq. L_sigma_def) is measured
- ``shift(theta, along)``             warm start for the next MPC step, ``along`` moving a
  sequence one control step on (``controls.ControlMap.shift``; default ``shift_sequence``)

A new family is a new class with these methods; the planner does not change.
``LogNormalMixtureFamily`` (Log-MPPI's normal log-normal noise) is one such; ``by_name`` builds
the families that ``MPPI(family=...)`` names.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError


def shift_sequence(sequence):
    """Drop the first step and repeat the last: the receding-horizon warm start. (T, ...)."""
    return jnp.concatenate([sequence[1:], sequence[-1:]], axis=0)


def _standard_normal(key, num_samples, shape, antithetic):
    """(N, *shape) standard normal draws; antithetic pairs ``(eps, -eps)`` if asked."""
    if antithetic:
        half = jax.random.normal(key, (num_samples // 2, *shape))
        return jnp.concatenate([half, -half], axis=0)
    return jax.random.normal(key, (num_samples, *shape))


class _MeanFamily:
    """What a family whose theta is its mean (T, nu) shares: the score ``Cov^-1 (u - mu)`` and
    the preconditioner ``P = Cov / tau`` from its ``covariance``, and the warm start."""

    def init(self, mean):
        """theta = the mean (T, nu)."""
        return mean

    def mean(self, theta):
        """The mean (T, nu) of ``theta``."""
        return theta

    def with_mean(self, theta, mean):
        """``theta`` with its mean replaced by ``mean`` (T, nu): the planner's projection of the
        mean into the control box under ``controls = "clip"``."""
        return mean

    def score(self, theta, samples):
        """``Cov^-1 (u - mu)`` for samples (N, T, nu) -> (N, T, nu)."""
        return (samples - theta) / self.covariance(theta)

    def precondition(self, theta, grad, temperature):
        """``P grad = Cov / tau * grad``, grad (T, nu) -> (T, nu)."""
        return self.covariance(theta) / temperature * grad

    def shift(self, theta, along=shift_sequence):
        """The receding-horizon warm start of the mean, (T, nu) -> (T, nu): ``along`` moves a
        sequence one control step on (default: drop the first step, repeat the last; a spline's
        knots: ``ControlMap.shift``)."""
        return along(theta)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GaussianFamily(_MeanFamily):
    """``N(mu, Sigma)`` with fixed diagonal ``Sigma = diag(sigma^2)`` (section 4); theta = mu.

    ``sigma`` has shape (T, nu) (a scalar is broadcast by ``make``). Score
    ``Sigma^-1 (u - mu)``; default preconditioner ``P = Sigma / tau``, with which a unit step
    is classical MPPI (eq. mppi_exact_update).
    """

    sigma: jax.Array
    antithetic: bool = dataclasses.field(default=True, metadata=dict(static=True))

    @classmethod
    def make(cls, sigma, horizon: int, nu: int, antithetic: bool = True) -> GaussianFamily:
        """The family with ``sigma`` (a scalar, (nu,) or (T, nu); validated by the algorithm)
        broadcast to (horizon, nu)."""
        sigma = jnp.broadcast_to(jnp.asarray(sigma, jnp.result_type(float)), (horizon, nu))
        return cls(sigma=sigma, antithetic=antithetic)

    def sample(self, theta, key, num_samples: int):
        """(N, T, nu) samples ``mu + sigma * eps`` (antithetic pairs when asked)."""
        return theta + self.sigma * _standard_normal(key, num_samples, theta.shape, self.antithetic)

    def covariance(self, theta):
        """The diagonal of Sigma, (T, nu)."""
        return self.sigma**2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LogNormalMixtureFamily(_MeanFamily):
    """Log-MPPI's normal log-normal (NLN) noise around a mean (Mohamed et al. 2022); theta = mu.

    A sample is ``u = mu + n * l`` element-wise, with ``n ~ N(0, sigma_n^2)`` and
    ``l ~ LogNormal(mu_ln, sigma_ln^2)``, i.e. ``l = exp(mu_ln + sigma_ln z)``, ``z ~ N(0, 1)``:
    ``mu_ln`` and ``sigma_ln`` are the mean and standard deviation of ``log l``. This is the
    parametrisation of the authors' implementation (IhabMohamed/log-MPPI_ros, ``mppi.py``: a
    curand log-normal draw times a normal draw, scaled by ``std_n``), whose noise variance
    (``utils.NLN`` with zero normal mean) is the one used here:
    ``Var(n l) = sigma_n^2 E[l^2] = sigma_n^2 exp(2 mu_ln + 2 sigma_ln^2)``. The perturbation has
    mean zero (n is symmetric and independent of l) and heavier tails than a Gaussian of the same
    variance (kurtosis ``3 exp(4 sigma_ln^2)``). Antithetic pairs flip the sign of n and share l,
    so they are ``mu +- eps`` as for the Gaussian family.

    Score and preconditioner: NOT the NLN's own. Its density ``int N(u; mu, sigma_n^2 l^2) p(l) dl``
    has no closed form, and its exact location score ``E[1 / (sigma_n^2 l^2) | u] (u - mu)``
    weights every sample by its own posterior precision. Log-MPPI instead updates the mean with
    the MPPI weighted average of the samples; in the paper's framing (eq. pgd_sampled) that is
    the preconditioned step with the score of the moment-matched Gaussian,
    ``score = Cov^-1 (u - mu)``, ``Cov = diag(Var(n l))`` and ``P = Cov / tau``, so a unit step
    gives ``mu <- sum_j wbar_j u_j`` exactly as eq. (mppi_exact_update) does for the Gaussian.
    Consequently the planner's ``grad_norm`` (and so its stopping rule) and the curvature
    estimate ``L_hat`` are those of that Gaussian surrogate evaluated on NLN samples, not of
    the free energy of this family. ``covariance()`` returns ``Var(n l)``.

    The algorithm's ``sigma`` and the sampling config's ``antithetic`` do not reach this family (its
    own
    parameters and ``antithetic`` do); the ``lipschitz`` and ``diameter`` step rules measure
    L_Sigma in this family's ``covariance()``, ``Var(n l)``, the moment-matched Gaussian's.

    ``sigma_n``, ``mu_ln`` and ``sigma_ln`` have shape (T, nu) (scalars are broadcast by ``make``).
    """

    sigma_n: jax.Array
    mu_ln: jax.Array
    sigma_ln: jax.Array
    antithetic: bool = dataclasses.field(default=True, metadata=dict(static=True))

    @classmethod
    def make(
        cls, sigma_n, mu_ln, sigma_ln, horizon: int, nu: int, antithetic: bool = True
    ) -> LogNormalMixtureFamily:
        """Validate (``HyperparameterError``) and broadcast the parameters to (horizon, nu)."""
        rules = (
            ("sigma_n", sigma_n, np.greater, " > 0"),
            ("mu_ln", mu_ln, None, ""),
            ("sigma_ln", sigma_ln, np.greater_equal, " >= 0"),
        )
        leaves = {}
        for name, value, compare, bound in rules:
            array = validate.real_array(value)
            if (
                array is None
                or not np.isfinite(array).all()
                or (compare is not None and not compare(array, 0).all())
            ):
                raise HyperparameterError(
                    f"{name} must be a finite number{bound} (or an array of them), got {value!r}"
                )
            if array.shape not in ((), (nu,), (horizon, nu), (horizon, 1)):
                raise HyperparameterError(
                    f"{name} has shape {array.shape}; expected a scalar, ({nu},) or ({horizon}, "
                    f"{nu}) for "
                    f"horizon {horizon} and {nu} decision actuators"
                )
            leaves[name] = jnp.broadcast_to(
                jnp.asarray(array, jnp.result_type(float)), (horizon, nu)
            )
        return cls(**leaves, antithetic=antithetic)

    @classmethod
    def with_variance(
        cls, sigma, sigma_ln, horizon: int, nu: int, antithetic: bool = True
    ) -> LogNormalMixtureFamily:
        """The NLN family whose perturbation variance is ``sigma^2``, like
        ``GaussianFamily(sigma)``.

        ``mu_ln = -sigma_ln^2`` makes ``E[l^2] = 1``, so ``sigma_n = sigma`` and the two families
        differ only in shape: ``sigma_ln`` sets how heavy the NLN's tails are (0: Gaussian).
        """
        sigma_ln = np.asarray(sigma_ln, np.float64)
        return cls.make(sigma, -(sigma_ln**2), sigma_ln, horizon, nu, antithetic)

    def sample(self, theta, key, num_samples: int):
        """(N, T, nu) samples ``mu + n * l`` (antithetic pairs share l)."""
        normal_key, log_key = jax.random.split(key)
        n = _standard_normal(normal_key, num_samples, theta.shape, self.antithetic)
        if self.antithetic:
            # Both members of a pair share l, so the pair is mu +- eps.
            half = jax.random.normal(log_key, (num_samples // 2, *theta.shape))
            z = jnp.concatenate([half, half], axis=0)
        else:
            z = jax.random.normal(log_key, (num_samples, *theta.shape))
        log_normal = jnp.exp(self.mu_ln + self.sigma_ln * z)
        return theta + self.sigma_n * n * log_normal

    def covariance(self, theta):
        """``Var(n l)`` per element, (T, nu). The score and the preconditioner are the
        moment-matched Gaussian's (see the class docstring), not the NLN's."""
        return self.sigma_n**2 * jnp.exp(2.0 * self.mu_ln + 2.0 * self.sigma_ln**2)


# Log-MPPI's log-normal spread sigma_ln: the one that the authors' code (log-MPPI_ros) derives
# from its default noise (std_n = 0.046: sigma_ln = sqrt(e^v (e^v - 1)), v = 0.046); with the
# variance matched to sigma^2 its tails are heavier than the Gaussian's (kurtosis 3.65, not 3).
LOG_MPPI_SIGMA_LN = 0.222


def by_name(name: str, sigma, horizon: int, nu: int, antithetic: bool = True):
    """The family ``MPPI.family`` names: ``"gaussian"`` (``GaussianFamily(sigma)``) or
    ``"log-mppi"`` (``LogNormalMixtureFamily.with_variance(sigma, LOG_MPPI_SIGMA_LN)``: the
    same variance sigma^2 per element, heavier tails)."""
    if name == "gaussian":
        return GaussianFamily.make(sigma, horizon, nu, antithetic)
    if name == "log-mppi":
        return LogNormalMixtureFamily.with_variance(
            sigma, LOG_MPPI_SIGMA_LN, horizon, nu, antithetic
        )
    raise HyperparameterError(f"family must be 'gaussian' or 'log-mppi', got {name!r}")
