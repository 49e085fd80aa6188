"""Invariants of the log-domain weights and the free-energy estimate."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp

from mjx_mppi.core import _free_energy as fe

RNG = np.random.default_rng(0)
# Multiples of 1/1024, so that adding a constant below is exact in float32.
COST = (np.round(RNG.uniform(0.0, 50.0, 200) * 1024) / 1024).astype(np.float32)
FEASIBLE = RNG.uniform(size=200) > 0.3


def weights(cost, feasible, tau):
    return np.asarray(
        fe.normalized_weights(fe.log_weights(jnp.asarray(cost), jnp.asarray(feasible), tau))
    )


def test_weights_sum_to_one_and_infeasible_weigh_exactly_zero():
    w = weights(COST, FEASIBLE, 2.0)
    assert w.sum() == pytest.approx(1.0, abs=1e-6)
    assert np.all(w[~FEASIBLE] == 0.0) and np.all(w[FEASIBLE] > 0)


def test_adding_a_constant_to_every_cost_changes_nothing():
    shifted = COST + np.float32(4096.0)
    np.testing.assert_array_equal(shifted - np.float32(4096.0), COST)
    np.testing.assert_allclose(
        weights(shifted, FEASIBLE, 2.0), weights(COST, FEASIBLE, 2.0), rtol=1e-5, atol=1e-12
    )


def test_small_temperature_selects_the_best_feasible_sample():
    w = weights(COST, FEASIBLE, 1e-6)
    best = np.flatnonzero(FEASIBLE)[np.argmin(COST[FEASIBLE])]
    assert w[best] == pytest.approx(1.0) and np.argmax(w) == best
    assert np.argmin(COST) != best or FEASIBLE[np.argmin(COST)]


def test_free_energy_matches_the_log_sum_exp_formula():
    tau = 3.0
    log_w = fe.log_weights(jnp.asarray(COST), jnp.asarray(FEASIBLE), tau)
    expected = -tau * (logsumexp(-COST[FEASIBLE].astype(np.float64) / tau) - np.log(len(COST)))
    assert float(fe.free_energy(log_w, tau)) == pytest.approx(expected, rel=1e-5)


def test_no_feasible_sample_gives_zero_weights_infinite_free_energy_and_no_nan():
    none = np.zeros(200, bool)
    log_w = fe.log_weights(jnp.asarray(COST), jnp.asarray(none), 1.0)
    w = fe.normalized_weights(log_w)
    assert np.all(np.asarray(w) == 0.0)
    assert float(fe.free_energy(log_w, 1.0)) == np.inf
    assert float(fe.effective_sample_size(w)) == 0.0
    grad = fe.gradient(w, jnp.ones((200, 3)), 1.0)
    assert np.all(np.asarray(grad) == 0.0)


def test_effective_sample_size_bounds():
    uniform = jnp.full(100, 0.01)
    assert float(fe.effective_sample_size(uniform)) == pytest.approx(100.0, rel=1e-5)
    one_hot = jnp.zeros(100).at[7].set(1.0)
    assert float(fe.effective_sample_size(one_hot)) == pytest.approx(1.0)


def test_tilted_covariance_matches_numpy_weighted_covariance():
    samples = RNG.standard_normal((50, 4, 2))
    w = RNG.uniform(size=50)
    w /= w.sum()
    expected = np.cov(samples.reshape(50, -1).T, aweights=w, bias=True)
    np.testing.assert_allclose(
        np.asarray(fe.tilted_covariance(jnp.asarray(w), jnp.asarray(samples))),
        expected,
        rtol=1e-4,
        atol=1e-6,
    )
