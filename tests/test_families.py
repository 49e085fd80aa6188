"""Sampling families: Log-MPPI's normal log-normal (NLN) family against its closed-form moments,
its antithetic pairs, the MPPI identity through the planner, and its fit to the family interface."""

import jax
import numpy as np
import pytest
from scipy.special import softmax

from mjx_mppi import HyperparameterError, Planner, Settings
from mjx_mppi.core._families import GaussianFamily, LogNormalMixtureFamily

HORIZON, NU = 4, 2
# Per-element parameters, so a broadcasting slip between them would show.
SIGMA_N = np.array([[0.7, 1.2]] * HORIZON)
MU_LN = np.array([[0.2, -0.3]] * HORIZON)
SIGMA_LN = np.array([[0.4, 0.25]] * HORIZON)


def nln(antithetic=True, horizon=HORIZON, nu=NU):
    return LogNormalMixtureFamily.make(SIGMA_N, MU_LN, SIGMA_LN, horizon, nu, antithetic=antithetic)


def test_variance_of_the_samples_is_sigma_n_squared_times_the_second_log_normal_moment():
    family = nln(antithetic=False)
    expected = SIGMA_N**2 * np.exp(2 * MU_LN + 2 * SIGMA_LN**2)
    np.testing.assert_allclose(np.asarray(family.covariance(None)), expected, rtol=1e-6)
    mean = np.full((HORIZON, NU), 0.5, np.float32)
    eps = np.asarray(family.sample(mean, jax.random.key(11), 200_000), np.float64) - mean
    # Relative standard error of a variance estimate is sqrt((kurtosis - 1) / N) ~ 0.5% here.
    np.testing.assert_allclose(eps.var(axis=0), expected, rtol=0.03)
    np.testing.assert_allclose(eps.mean(axis=0), 0.0, atol=0.02)
    # Heavier tails than the Gaussian of the same variance (NLN kurtosis 3 exp(4 sigma_ln^2) > 3).
    kurtosis = (eps**4).mean(axis=0) / eps.var(axis=0) ** 2
    assert (kurtosis > 3.5).all()


def test_with_variance_matches_the_gaussian_variance():
    family = LogNormalMixtureFamily.with_variance(1.5, 0.5, HORIZON, NU)
    np.testing.assert_allclose(np.asarray(family.covariance(None)), 2.25, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(family.mu_ln), -0.25)


def test_antithetic_pairs_flip_the_normal_factor_and_share_the_log_normal_one():
    family = nln(antithetic=True)
    eps = np.asarray(family.sample(np.zeros((HORIZON, NU), np.float32), jax.random.key(5), 64))
    np.testing.assert_array_equal(eps[:32], -eps[32:])
    assert len(np.unique(np.abs(eps[:, 0, 0]))) == 32  # the pairs differ from one another
    mean = np.linspace(-1.0, 1.0, HORIZON * NU, dtype=np.float32).reshape(HORIZON, NU)
    u = np.asarray(family.sample(mean, jax.random.key(5), 64), np.float64)
    np.testing.assert_allclose(u[:32] + u[32:], np.broadcast_to(2 * mean, u[:32].shape), atol=1e-5)
    plain = np.asarray(
        nln(antithetic=False).sample(np.zeros((HORIZON, NU), np.float32), jax.random.key(5), 64)
    )
    assert not np.allclose(plain[:32], -plain[32:])


def test_zero_log_normal_spread_is_the_gaussian_family():
    family = LogNormalMixtureFamily.make(0.6, np.log(0.5), 0.0, HORIZON, NU)
    gaussian = GaussianFamily.make(0.3, HORIZON, NU)
    mean = np.zeros((HORIZON, NU), np.float32)
    u = np.asarray(family.sample(mean, jax.random.key(2), 16))
    np.testing.assert_allclose(
        np.asarray(family.covariance(mean)), np.asarray(gaussian.covariance(mean)), rtol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(family.score(mean, u)), np.asarray(gaussian.score(mean, u)), rtol=1e-5
    )


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(sigma_n=0.0, mu_ln=0.0, sigma_ln=0.5), "sigma_n"),
        (dict(sigma_n=1.0, mu_ln=float("inf"), sigma_ln=0.5), "mu_ln"),
        (dict(sigma_n=1.0, mu_ln=0.0, sigma_ln=-0.1), "sigma_ln"),
        (dict(sigma_n=np.ones(3), mu_ln=0.0, sigma_ln=0.5), "sigma_n"),
    ],
)
def test_invalid_parameters_are_rejected_by_name(kwargs, name):
    with pytest.raises(HyperparameterError, match=name):
        LogNormalMixtureFamily.make(**kwargs, horizon=HORIZON, nu=NU)


@pytest.fixture(scope="module")
def nln_planner(di_task):
    # The planner is unchanged: the family comes in as an argument (step_size "mppi", eta = 1).
    config = Settings().replace(
        num_samples=64,
        iterations=5,
        temperature=1.0,
        step_size="mppi",
        seed=3,
        curvature_diagnostic=True,
    )
    family = LogNormalMixtureFamily.with_variance(0.3, 0.5, di_task.horizon, di_task.nu)
    return Planner(di_task, config, family=family)


def test_unit_step_is_the_weighted_mean_of_the_nln_samples(nln_planner, di_task):
    state = nln_planner.init(np.full((10, 1), -0.1))
    new_state, info = nln_planner.update(state)
    _, sample_key, _ = jax.random.split(state.key, 3)  # the key split of Planner._update
    u = np.asarray(state.family.sample(state.theta, sample_key, 64), np.float64)
    out = nln_planner.rollout(u, di_task.qpos0, di_task.qvel0)
    cost, feasible = np.asarray(out.cost, np.float64), np.asarray(out.feasible)
    assert 0 < feasible.sum() < len(feasible)
    w = np.where(feasible, softmax(np.where(feasible, -cost, -np.inf)), 0.0)
    np.testing.assert_allclose(
        np.asarray(new_state.theta), np.tensordot(w, u, axes=1), rtol=1e-5, atol=1e-6
    )
    assert float(info.step_size) == 1.0 and int(info.status) == 0


def test_the_family_plugs_into_the_planner_and_its_parameters_are_array_leaves(nln_planner):
    result = nln_planner.plan()
    d = result.diagnostics
    assert result.iterations == 5 and result.feasible
    assert (
        np.all(d.status == 0)
        and np.all(np.isfinite(d.grad_norm))
        and np.all(np.isfinite(d.lipschitz_estimate))
    )
    if nln_planner.sampling.plan_choice == "best":  # never worse than a recorded sample
        assert result.cost <= np.min(d.best_sample_cost) + 1e-5
    else:  # "mean": the final mean
        np.testing.assert_array_equal(result.controls, result.final_mean)
    # sigma_n, mu_ln, sigma_ln live in the state: another value reuses the compiled update.
    state = nln_planner.init()
    nln_planner.update(state)
    compiled = nln_planner.update._cache_size()
    wider = LogNormalMixtureFamily.with_variance(0.6, 0.8, 10, 1)
    _, info = nln_planner.update(state._replace(family=wider))
    assert nln_planner.update._cache_size() == compiled
    assert len(jax.tree.leaves(wider)) == 3 and np.isfinite(float(info.free_energy))


def test_the_config_names_the_family_and_log_mppi_matches_the_gaussian_variance(di_task):
    from mjx_mppi import HyperparameterError
    from mjx_mppi.core._families import LOG_MPPI_SIGMA_LN

    planner = Planner(di_task, Settings().replace(num_samples=16, sigma=0.3, family="log-mppi"))
    family = planner.init().family
    assert isinstance(family, LogNormalMixtureFamily)
    np.testing.assert_allclose(np.asarray(family.sigma_ln), LOG_MPPI_SIGMA_LN)
    np.testing.assert_allclose(np.asarray(family.covariance(None)), 0.09, rtol=1e-5)
    assert isinstance(
        Planner(di_task, Settings().replace(num_samples=16, sigma=0.3)).init().family,
        GaussianFamily,
    )
    with pytest.raises(
        HyperparameterError, match=r"family must be one of \['gaussian', 'log-mppi'\]"
    ):
        Settings().replace(family="cem")
