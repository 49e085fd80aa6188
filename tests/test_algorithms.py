"""Update rules beyond the paper (mjx_mppi.core.algorithms._rules, mjx_mppi.core._learned_sigma)
against closed forms.

On the unconstrained quadratic of tests/test_theory.py (QUAD: f = 1/2 u'Qu + c'u, m = 8, pure-JAX
rollouts, so nothing MJX is compiled), the Gaussian tilt of N(mu, diag(sigma^2)) by exp(-f/tau)
is Gaussian with precision Sigma^-1 + Q/tau. That gives covariance adaptation's exact update
(mean and log sigma) and its fixed point (mu = u*, sigma = sigma_min: F has no minimiser in
sigma). CEM's refit and predictive sampling's jump are checked against numpy on samples rebuilt
from the key, with infeasible samples that are cheaper than every feasible one.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_mppi import HyperparameterError, Planner, Settings
from mjx_mppi.core._families import GaussianFamily
from mjx_mppi.core._learned_sigma import DiagonalGaussianFamily, GaussianParams
from mjx_mppi.core.algorithms._cem import elite_weights, num_elites
from mjx_mppi.core.algorithms._predictive import best_weights
from test_theory import (
    BOX,
    NU,
    SIGMA_STEP,
    TWO_SLIDES,
    U_OPT,
    M,
    Q,
    T,
    _rollout_of,
    exact_F,
    quad_cost_jax,
    quad_cost_np,
    tilt,
)

N_BIG = 20000


@pytest.fixture(scope="module")
def quad_task():
    import mujoco

    from mjx_mppi import make_task

    return make_task(mujoco.MjModel.from_xml_string(TWO_SLIDES), horizon=T, body="a")


def planner_for(task, lower=-BOX, upper=BOX, **config):
    """A planner on QUAD, feasible iff every u_i is in [lower, upper]."""
    return Planner(
        task,
        Settings().replace(**{"temperature": 1.0, "seed": 0, **config}),
        rollout=_rollout_of(quad_cost_jax, T, NU, 2, lower, upper),
    )


def with_theta(state, mu, sigma):
    """The state with theta = (mu, log sigma), both (T, nu)."""
    dtype = state.qpos0.dtype
    mu = jnp.asarray(np.broadcast_to(mu, (T, NU)), dtype)
    return state._replace(
        theta=GaussianParams(mu, jnp.log(jnp.asarray(np.broadcast_to(sigma, (T, NU)), dtype))),
        best_controls=mu,
    )


def drawn_samples(state, num_samples):
    """The samples an update draws, rebuilt from the key split of ``Planner._update`` (key,
    sample_key, log_key): N/2 standard normals, antithetic +-, at the state's mean and sigma."""
    _, sample_key, _ = jax.random.split(state.key, 3)
    half = np.asarray(jax.random.normal(sample_key, (num_samples // 2, T, NU)), np.float64)
    mean = state.family.mean(state.theta)
    sigma = np.sqrt(np.asarray(state.family.covariance(state.theta), np.float64))
    return (np.asarray(mean, np.float64) + sigma * np.concatenate([half, -half])).reshape(
        num_samples, M
    )


def exact_cov_adapt_step(mu, sigma, tau, eta, low=0.0, high=np.inf):
    """The exact natural-gradient step (docs/algorithms.md) on QUAD: with (m, C) the tilt's mean and
    covariance, mu + eta (m - mu) and log sigma + eta/2 ((C_ii + (m_i - mu_i)^2) / sigma_i^2 - 1),
    clipped to [log low, log high]. Vectors (M,)."""
    m, cov = tilt(mu, sigma**2, tau)
    ratio = (np.diag(cov) + (m - mu) ** 2) / sigma**2
    with np.errstate(divide="ignore"):  # log 0 = -inf: no lower bound
        log_sigma = np.clip(np.log(sigma) + eta / 2 * (ratio - 1.0), np.log(low), np.log(high))
    return mu + eta * (m - mu), np.exp(log_sigma)


def test_score_is_the_gradient_of_the_log_density_and_P_the_inverse_fisher():
    family = DiagonalGaussianFamily.make(SIGMA_STEP, T, NU, sigma_min=0.01, sigma_max=5.0)
    mu = jnp.asarray(np.linspace(-0.5, 0.5, M).reshape(T, NU), jnp.float32)
    theta = family.init(mu)
    np.testing.assert_allclose(np.exp(np.asarray(theta.log_sigma)), SIGMA_STEP, rtol=1e-6)

    def log_density(params, u):
        sigma = jnp.exp(params.log_sigma)
        return jnp.sum(
            -0.5 * ((u - params.mean) / sigma) ** 2 - params.log_sigma - 0.5 * jnp.log(2 * jnp.pi)
        )

    u = family.sample(theta, jax.random.key(3), 6)
    autodiff = jax.vmap(jax.grad(log_density), in_axes=(None, 0))(theta, u)
    score = family.score(theta, u)
    for name in ("mean", "log_sigma"):
        np.testing.assert_allclose(
            np.asarray(getattr(score, name)),
            np.asarray(getattr(autodiff, name)),
            rtol=1e-4,
            atol=1e-5,
        )
    # Fisher information E[score score^T] per element: 1/sigma^2 (mean), 2 (log sigma), 0 across.
    many = family.score(theta, family.sample(theta, jax.random.key(4), 400_000))
    mean_score, log_score = (
        np.asarray(many.mean, np.float64),
        np.asarray(many.log_sigma, np.float64),
    )
    np.testing.assert_allclose((mean_score**2).mean(axis=0) * SIGMA_STEP**2, 1.0, rtol=0.02)
    np.testing.assert_allclose((log_score**2).mean(axis=0), 2.0, rtol=0.03)
    assert np.abs((mean_score * log_score).mean(axis=0) * SIGMA_STEP).max() < 0.02
    # The default preconditioner is the inverse Fisher over tau.
    grad = GaussianParams(jnp.ones((T, NU)), jnp.ones((T, NU)))
    direction = family.precondition(theta, grad, 0.5)
    np.testing.assert_allclose(np.asarray(direction.mean), SIGMA_STEP**2 / 0.5, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(direction.log_sigma), 1.0, rtol=1e-6)
    # Same key and sigma: the same samples as the fixed-covariance family (sigma = exp(log sigma)
    # to float32 rounding).
    fixed = GaussianFamily.make(SIGMA_STEP, T, NU).sample(mu, jax.random.key(3), 6)
    np.testing.assert_allclose(np.asarray(u), np.asarray(fixed), rtol=1e-6, atol=1e-7)


def test_cov_adapt_step_matches_the_closed_form_tilt(quad_task):
    """N = 100000 antithetic, eta = 1, tau = 1, per-element sigma, bounds inactive, the mean 0.8
    from
    u* along Q's second stiffest eigenvector: the updated mean and log sigma against the exact step
    from the tilt's mean and covariance.

    Monte Carlo scale (ESS ~ 53000; antithetic pairs share (u - mu)^2, so about half that for
    log sigma): thresholds 0.03 on the mean error ||Sigma^-1/2 (mu_1 - m)|| and
    0.02 on log sigma's largest per-element error. The checks
    can fail: a frozen log sigma, the step with P = 1/tau on log sigma (not the inverse Fisher's
    1/(2 tau)) and moment matching (log sigma + 1/2 log r instead of + 1/2 (r - 1)) each land more
    than 2.5 thresholds away (asserted).
    """
    num = 100_000
    planner = planner_for(
        quad_task,
        num_samples=num,
        iterations=1,
        sigma=SIGMA_STEP,
        algorithm="cov-adapt",
        sigma_min=0.01,
        sigma_max=5.0,
    )
    mu0 = U_OPT + 0.8 * np.linalg.eigh(Q)[1][:, -2]
    state = planner.init(mu0.reshape(T, NU), seed=5)
    new_state, info = planner.update(state)
    assert float(info.acceptance) == 1.0 and float(info.ess) > 0.4 * num
    sigma0 = SIGMA_STEP.reshape(-1)
    mean, sigma = exact_cov_adapt_step(mu0, sigma0, 1.0, 1.0)
    mean_error = np.linalg.norm(
        (np.asarray(new_state.theta.mean, np.float64).reshape(-1) - mean) / sigma0
    )
    log_error = np.abs(
        np.asarray(new_state.theta.log_sigma, np.float64).reshape(-1) - np.log(sigma)
    )
    assert mean_error < 0.03 and log_error.max() < 0.02, (mean_error, log_error)
    m, cov = tilt(mu0, sigma0**2, 1.0)
    ratio = (np.diag(cov) + (m - mu0) ** 2) / sigma0**2
    for wrong in (
        np.log(sigma0),
        np.log(sigma0) + (ratio - 1.0),
        np.log(sigma0) + 0.5 * np.log(ratio),
    ):
        assert np.abs(wrong - np.log(sigma)).max() > 2.5 * 0.02


def test_cov_adapt_fixed_point_is_the_optimum_at_sigma_min(quad_task):
    """The exact iteration from mu = 0, sigma = 0.3 (tau = 0.01, eta = 1) reaches mu = u* and sigma
    =
    sigma_min = 0.05 in 60 steps (F falls as sigma falls at u*: no interior minimiser in sigma);
    without the bound its sigma keeps falling (asserted), so the bound is what stops it. The
    sampled planner (N = 4096, 60 iterations) ends with every sigma exactly at sigma_min, its mean
    within 1e-3 of u* and its last F_hat within 2 % of the
    closed-form F(u*, sigma_min) = f* + tau/2 log det(I + sigma_min^2 Q / tau)."""
    tau, low, sigma0 = 0.01, 0.05, 0.3
    mu, sigma = np.zeros(M), np.full(M, sigma0)
    free_mu, free_sigma = mu, sigma
    for _ in range(60):
        mu, sigma = exact_cov_adapt_step(mu, sigma, tau, 1.0, low=low)
        free_mu, free_sigma = exact_cov_adapt_step(free_mu, free_sigma, tau, 1.0)
    np.testing.assert_allclose(mu, U_OPT, atol=1e-5)
    np.testing.assert_allclose(sigma, low, rtol=1e-12)
    assert free_sigma.max() < 0.5 * low
    planner = planner_for(
        quad_task,
        num_samples=4096,
        iterations=60,
        sigma=sigma0,
        temperature=tau,
        algorithm="cov-adapt",
        sigma_min=low,
    )
    state, info = planner.optimize(planner.init(np.zeros((T, NU))))
    np.testing.assert_allclose(np.exp(np.asarray(state.theta.log_sigma)), low, rtol=1e-5)
    assert np.abs(np.asarray(state.theta.mean).reshape(-1) - U_OPT).max() < 1e-3
    fixed_point_F = exact_F(U_OPT, np.full(M, low**2), tau)
    assert float(info.free_energy[-1]) == pytest.approx(fixed_point_F, rel=0.02), (
        float(info.free_energy[-1]),
        fixed_point_F,
    )


def test_sigma_grows_far_from_the_optimum_and_stops_at_sigma_max(quad_task):
    """Far from u* the tilt's mean moves several sigmas, so (m - mu)^2 / sigma^2 > 1 and sigma grows
    (tau = 0.5, sigma 0.1, mu = u* + 2): sigma_max = 0.15 caps it. Each of 5 updates keeps sigma in
    [sigma_min, sigma_max], and the elements whose exact step at least doubles sigma_max (three
    of them) sit exactly at it after the first update (the sampled step there: 0.18 .. 0.24)."""
    low, high, sigma0, tau = 0.02, 0.15, 0.1, 0.5
    planner = planner_for(
        quad_task,
        num_samples=4096,
        iterations=1,
        sigma=sigma0,
        temperature=tau,
        algorithm="cov-adapt",
        sigma_min=low,
        sigma_max=high,
    )
    mu0 = U_OPT + 2.0
    state = planner.init(mu0.reshape(T, NU), seed=2)
    _, unbounded = exact_cov_adapt_step(mu0, np.full(M, sigma0), tau, 1.0)
    capped = unbounded > 2 * high
    assert capped.sum() == 3, unbounded
    for k in range(5):
        state, _ = planner.update(state)
        sigma = np.exp(np.asarray(state.theta.log_sigma, np.float64)).reshape(-1)
        assert (sigma >= low * (1 - 1e-6)).all() and (sigma <= high * (1 + 1e-6)).all(), sigma
        if k == 0:
            np.testing.assert_allclose(sigma[capped], high, rtol=1e-6)


def test_cem_refits_mean_and_variance_to_the_feasible_elites(quad_task):
    """One CEM update with u_i >= -0.25 feasible (the cheap side of the bound is infeasible):
    numpy picks the 5 % cheapest feasible samples of the rebuilt batch, and the smoothed refit
    (a = 0.7) of their mean and variance is the new theta; the trace's weights are 1/205 on exactly
    those; ESS = 205. A refit that let infeasible samples in would differ (asserted)."""
    planner = planner_for(
        quad_task,
        lower=-0.25,
        upper=np.inf,
        num_samples=4096,
        iterations=1,
        sigma=0.3,
        algorithm="cem",
        elite_fraction=0.05,
        smoothing=0.7,
        sigma_min=0.01,
        logged_samples=2,
    )
    count = num_elites(planner.algorithm.elite_fraction, planner.sampling.num_samples)
    assert count == 205
    mu0 = np.full((T, NU), 0.2)
    state = planner.init(mu0, seed=4)
    new_state, info = planner.update(state)
    u = drawn_samples(state, 4096)
    cost = quad_cost_np(u)
    feasible = (u >= -0.25).all(axis=1)
    assert not feasible[np.argmin(cost)]  # the cheapest sample is infeasible
    elite = np.flatnonzero(feasible)[np.argsort(cost[feasible])[:count]]
    mean, variance = u[elite].mean(axis=0), u[elite].var(axis=0)
    expected_mean = 0.3 * mu0.reshape(-1) + 0.7 * mean
    expected_sigma = np.sqrt(0.3 * 0.3**2 + 0.7 * variance)
    np.testing.assert_allclose(
        np.asarray(new_state.theta.mean).reshape(-1), expected_mean, atol=2e-5
    )
    np.testing.assert_allclose(
        np.exp(np.asarray(new_state.theta.log_sigma)).reshape(-1), expected_sigma, rtol=2e-4
    )
    weights = np.asarray(info.weights)
    assert set(np.flatnonzero(weights)) == set(elite)
    np.testing.assert_allclose(weights[elite], 1 / count, rtol=1e-6)
    assert float(info.ess) == pytest.approx(count, rel=1e-4)
    unmasked = np.argsort(cost)[:count]
    assert (
        np.abs(0.3 * mu0.reshape(-1) + 0.7 * u[unmasked].mean(axis=0) - expected_mean).max() > 1e-2
    )


def test_elite_and_best_weights_never_pick_an_infeasible_sample():
    """Fewer feasible samples than elites: the elites are the feasible ones only (the two cheapest
    samples are infeasible); none feasible: all weights zero (the planner then skips the update)."""
    cost = jnp.asarray([3.0, 1.0, 0.5, 0.0, 5.0, 9.0])
    feasible = jnp.asarray([True, True, False, False, True, False])
    np.testing.assert_allclose(
        np.asarray(elite_weights(cost, feasible, 4)), [1 / 3, 1 / 3, 0, 0, 1 / 3, 0], rtol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(elite_weights(cost, feasible, 2)), [0.5, 0.5, 0, 0, 0, 0], rtol=1e-6
    )
    np.testing.assert_array_equal(np.asarray(best_weights(cost, feasible)), [0, 1, 0, 0, 0, 0])
    none = jnp.zeros(6, bool)
    assert (
        not np.asarray(elite_weights(cost, none, 4)).any()
        and not np.asarray(best_weights(cost, none)).any()
    )


def test_predictive_sampling_jumps_to_the_best_feasible_candidate(quad_task):
    """Predictive sampling: the new mean is the cheapest feasible sample of the rebuilt batch (to
    float32), sigma is unchanged, ESS = 1; from a mean cheaper than every sample (u* itself) the
    mean stays and grad_norm is 0."""
    planner = planner_for(
        quad_task,
        lower=-0.25,
        upper=np.inf,
        num_samples=512,
        iterations=1,
        sigma=0.3,
        algorithm="predictive",
    )
    mu0 = np.full((T, NU), 0.2)
    state = planner.init(mu0, seed=8)
    new_state, info = planner.update(state)
    u = drawn_samples(state, 512)
    cost = np.where((u >= -0.25).all(axis=1), quad_cost_np(u), np.inf)
    assert quad_cost_np(u).min() < cost.min()  # an infeasible sample is cheaper still
    np.testing.assert_allclose(
        np.asarray(new_state.theta).reshape(-1), u[np.argmin(cost)], atol=1e-6
    )
    assert float(info.ess) == 1.0 and float(info.grad_norm) > 0
    np.testing.assert_array_equal(
        np.asarray(new_state.family.sigma), np.asarray(state.family.sigma)
    )
    boxed = planner_for(quad_task, num_samples=512, iterations=1, sigma=0.3, algorithm="predictive")
    at_optimum = boxed.init(U_OPT.reshape(T, NU), seed=8)
    kept, info = boxed.update(at_optimum)
    np.testing.assert_array_equal(np.asarray(kept.theta), np.asarray(at_optimum.theta))
    assert float(info.grad_norm) == 0.0 and float(info.mean_cost) <= float(info.best_sample_cost)


def test_warm_start_shifts_mean_and_log_sigma():
    family = DiagonalGaussianFamily.make(np.arange(1.0, T + 1)[:, None] * np.ones((1, NU)), T, NU)
    theta = family.init(jnp.asarray(np.arange(M, dtype=np.float32).reshape(T, NU)))
    shifted = family.shift(theta)
    for name in ("mean", "log_sigma"):
        old, new = np.asarray(getattr(theta, name)), np.asarray(getattr(shifted, name))
        np.testing.assert_array_equal(new[:-1], old[1:])
        np.testing.assert_array_equal(new[-1], old[-1])


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(algorithm="cma"), "algorithm"),
        (dict(algorithm="cov-adapt", step_size="lipschitz"), "step_size"),
        (dict(algorithm="cem", step_size="fixed"), "step_size"),
        (dict(algorithm="cem", family="log-mppi"), "family"),
        (dict(sigma_min=0.1), "sigma_min"),
        (dict(algorithm="cem", sigma_max=-1.0), "sigma_max"),
        (dict(algorithm="cem", elite_fraction=0.0), "elite_fraction"),
        (dict(algorithm="cem", smoothing=1.5), "smoothing"),
    ],
)
def test_bad_algorithm_options_raise_by_name(changes, field):
    with pytest.raises(HyperparameterError, match=field):
        Settings().replace(**changes)


def test_sigma_outside_its_bounds_and_a_family_without_refit_are_refused(quad_task):
    with pytest.raises(HyperparameterError, match="sigma_min <= sigma <= sigma_max"):
        planner_for(quad_task, sigma=0.3, algorithm="cov-adapt", sigma_min=0.5)
    with pytest.raises(HyperparameterError, match="refit"):
        Planner(
            quad_task, Settings().replace(algorithm="cem"), family=GaussianFamily.make(0.3, T, NU)
        )
