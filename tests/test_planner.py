"""The preconditioned-gradient planner: MPPI identity, determinism, the Gaussian tilt, Theorem 1,
the paper's LQR optimality gap, and hyperparameter validation."""

import jax
import numpy as np
import pytest
from scipy.special import softmax

from mjx_mppi.baselines import solve_qp
from mjx_mppi.errors import HyperparameterError
from mjx_mppi import Planner, PlannerConfig
from mjx_mppi.datatypes import NO_FEASIBLE_SAMPLE
from mjx_mppi.step_size import lipschitz_constant


def samples_of(planner, state):
    """The samples an update draws from `state` (same key split as Planner._update)."""
    _, sample_key, _ = jax.random.split(state.key, 3)
    return np.asarray(state.family.sample(state.theta, sample_key, planner.config.num_samples), np.float64)


def test_unit_step_with_sigma_over_tau_is_classical_mppi(small_planner, di_task):
    state = small_planner.init(np.full((10, 1), -0.1))
    new_state, info = small_planner.update(state)
    u = samples_of(small_planner, state)
    out = small_planner.rollout(u, di_task.qpos0, di_task.qvel0)
    cost, feasible = np.asarray(out.cost, np.float64), np.asarray(out.feasible)
    assert 0 < feasible.sum() < len(feasible)
    w = np.where(feasible, softmax(np.where(feasible, -cost, -np.inf)), 0.0)
    classical = np.tensordot(w, u, axes=1)  # eq. (mppi_exact_update)
    np.testing.assert_allclose(np.asarray(new_state.theta), classical, rtol=1e-5, atol=1e-6)
    assert float(info.step_size) == 1.0


def test_k_iterations_equal_k_single_updates_bitwise(small_planner):
    state = small_planner.init()
    looped, diagnostics = small_planner.optimize(state)
    single = state
    for k in range(small_planner.config.iterations):
        single, info = small_planner.update(single)
        np.testing.assert_array_equal(np.asarray(diagnostics.mean[k]), np.asarray(info.mean))
        np.testing.assert_array_equal(np.asarray(diagnostics.free_energy[k]), np.asarray(info.free_energy))
    np.testing.assert_array_equal(np.asarray(looped.theta), np.asarray(single.theta))
    np.testing.assert_array_equal(np.asarray(looped.best_controls), np.asarray(single.best_controls))


def test_diagnostics_are_consistent(small_planner):
    result = small_planner.plan()
    d = result.diagnostics
    assert result.iterations == 5 and d.free_energy.shape == (5,)
    assert np.all((d.acceptance >= 0) & (d.acceptance <= 1))
    assert np.all((d.ess >= 1) & (d.ess <= 64 + 1e-3))
    assert np.all(d.status == 0) and np.all(np.isfinite(d.grad_norm))
    assert np.all(np.isnan(d.lipschitz_estimate))  # opt-in diagnostic (PlannerConfig.curvature_diagnostic)
    # The plan is the best feasible candidate seen; it cannot be worse than any recorded one.
    assert result.feasible and result.cost <= np.min(d.best_sample_cost) + 1e-5
    assert result.source in ("mean", "best_sample")


def test_all_samples_infeasible_skips_the_update_without_nan(small_planner):
    # A mean far outside |u| <= 1: with sigma = 0.3 no sample is within the control bounds.
    start = np.full((10, 1), 5.0)
    state = small_planner.init(start)
    new_state, info = small_planner.update(state)
    assert int(info.status) == NO_FEASIBLE_SAMPLE and float(info.acceptance) == 0.0
    np.testing.assert_array_equal(np.asarray(new_state.theta), start.astype(np.float32))
    # L_hat is NaN by design here: "not computed" (opt-in diagnostic), not a fault.
    assert np.isnan(float(info.lipschitz_estimate))
    for leaf in jax.tree.leaves(new_state._replace(key=None)) + list(info._replace(lipschitz_estimate=0.0)):
        assert not np.isnan(np.asarray(leaf)).any()
    result = small_planner.plan(start)
    assert not result.feasible and not np.isnan(result.controls).any()


def test_many_infeasible_iterations_keep_the_last_usable_plan(small_planner):
    state, _ = small_planner.optimize(small_planner.init())
    assert np.isfinite(float(state.best_cost))
    # Move the start outside the state bounds' reach: x0 = 4.9, v0 = 1 leaves [-5, 5] at once.
    stuck = state._replace(qpos0=state.qpos0 * 0 + 4.9, qvel0=state.qvel0 * 0 + 1.0)
    after, info = small_planner.optimize(stuck)
    assert np.all(np.asarray(info.status) == NO_FEASIBLE_SAMPLE)
    np.testing.assert_array_equal(np.asarray(after.theta), np.asarray(state.theta))
    np.testing.assert_array_equal(np.asarray(after.best_controls), np.asarray(state.best_controls))
    assert not any(np.isnan(np.asarray(x)).any() for x in info._replace(lipschitz_estimate=0.0))


def test_early_stop_on_the_preconditioned_gradient_norm(di_task):
    config = PlannerConfig(num_samples=64, iterations=50, sigma=0.3, tolerance=1e6, seed=3)
    result = Planner(di_task, config).plan()
    assert result.converged and result.iterations == 1


def gaussian_tilt(qp, mean, sigma_sq, tau):
    """E_rho[u] = (Sigma^-1 + Q/tau)^-1 (Sigma^-1 mu - c/tau), the appendix's closed form."""
    precision = np.eye(len(mean)) / sigma_sq + qp.Q / tau
    return np.linalg.solve(precision, mean / sigma_sq - qp.c / tau)


@pytest.mark.parametrize("num_samples", [100, 10000])
def test_sampled_update_converges_to_the_closed_form_gaussian_tilt(di_task, di_qp, num_samples, request):
    sigma, tau = 0.02, 5.0
    config = PlannerConfig(num_samples=num_samples, iterations=1, sigma=sigma, temperature=tau, step_size="mppi")
    planner = Planner(di_task, config)
    mean = np.zeros((10, 1))  # the state stays at rest at 2.5: far from every bound
    exact = gaussian_tilt(di_qp, mean.reshape(-1), sigma**2, tau)
    errors = []
    for seed in range(4):
        state, info = planner.update(planner.init(mean, seed=seed))
        assert float(info.acceptance) == 1.0
        errors.append(np.linalg.norm(np.asarray(state.theta).reshape(-1) - exact) / sigma)
    error = float(np.mean(errors))
    request.config.cache.set(f"tilt_error/{num_samples}", error)
    # Monte Carlo error ~ 1/sqrt(N) in units of sigma.
    assert error < {100: 1.5, 10000: 0.15}[num_samples]
    if num_samples == 10000:
        small = request.config.cache.get("tilt_error/100", None)
        if small is not None:
            assert error < small / 3


def exact_free_energy(qp, mean, sigma_sq, tau):
    """F(mu) = -tau log E_N(mu, Sigma)[exp(-f/tau)] for f = 1/2 u^T Q u + c^T u (no constraints)."""
    m = len(mean)
    precision = np.eye(m) / sigma_sq + qp.Q / tau
    b = mean / sigma_sq - qp.c / tau
    log_z = -0.5 * np.linalg.slogdet(np.eye(m) + sigma_sq * qp.Q / tau)[1] + 0.5 * b @ np.linalg.solve(precision, b)
    log_z -= 0.5 * mean @ mean / sigma_sq
    return -tau * log_z


@pytest.mark.parametrize("sigma_sq, tau", [(1e-4, 1.0), (1e-2, 1.0), (1e-4, 0.1)])
def test_theorem_1_descent_on_the_exact_iteration(di_qp, sigma_sq, tau):
    L = float(lipschitz_constant(di_qp.Q, np.full(10, sigma_sq), tau))
    assert L == pytest.approx(1 - tau / (tau + sigma_sq * np.linalg.eigvalsh(di_qp.Q)[-1]))
    for eta in (0.5 / L, 1.0 / L, 1.9 / L):
        mu = np.zeros(10)
        F = exact_free_energy(di_qp, mu, sigma_sq, tau)
        for _ in range(30):
            grad = -tau / sigma_sq * (gaussian_tilt(di_qp, mu, sigma_sq, tau) - mu)  # eq. (grad_gaussian_conv)
            norm_sq = grad @ (sigma_sq / tau * grad)
            mu = mu - eta * sigma_sq / tau * grad
            F_next = exact_free_energy(di_qp, mu, sigma_sq, tau)
            assert F_next <= F - eta * (1 - eta * L / 2) * norm_sq + 1e-9 * max(1.0, abs(F))  # eq. (descent_general)
            F = F_next
    # Beyond 2/L the iteration diverges along the top eigenvector: the bound is not vacuous.
    mu = np.zeros(10)
    values = []
    for _ in range(60):
        mu = mu + 2.2 / L * (gaussian_tilt(di_qp, mu, sigma_sq, tau) - mu)
        values.append(exact_free_energy(di_qp, mu, sigma_sq, tau))
    assert values[-1] > values[0]


def test_lqr_reaches_the_papers_optimality_gap(di_task, di_qp):
    """The paper's settings (N=1000, sigma^2=1e-4, tau=1, eta=1/L) within 2000 iterations."""
    planner = Planner(di_task)  # the task file's defaults are the paper's settings
    assert planner.config.step_size == "lipschitz" and planner.config.iterations == 2000
    result = planner.plan()
    _, f_star = solve_qp(di_qp)
    assert planner.lipschitz == pytest.approx(1 - 1 / (1 + 1e-4 * np.linalg.eigvalsh(di_qp.Q)[-1]), rel=1e-4)
    assert result.feasible and result.cost - f_star < 0.1
    assert di_qp.is_feasible(result.controls, tol=1e-5)


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(temperature=0.0), "temperature"),
        (dict(temperature=-1.0), "temperature"),
        (dict(sigma=0.0), "sigma"),
        (dict(sigma=[0.1, -0.1]), "sigma"),
        (dict(num_samples=1), "num_samples"),
        (dict(num_samples=33), "num_samples must be even"),
        (dict(eta=0.0), "eta"),
        (dict(tolerance=-1e-3), "tolerance"),
        (dict(iterations=0), "iterations"),
        (dict(step_size="newton"), "step_size"),
        (dict(temperature=float("nan")), "temperature"),
    ],
)
def test_bad_hyperparameters_raise_before_compiling(changes, field):
    with pytest.raises(HyperparameterError, match=field):
        PlannerConfig(**changes)


def test_diameter_policy_uses_theorem_2_bound(di_task):
    planner = Planner(di_task, PlannerConfig(num_samples=64, iterations=1, sigma=0.5, step_size="diameter"))
    planner.init()
    diameter_sq = 10 * 2.0**2 / 0.25
    assert planner.lipschitz == pytest.approx(max(1.0, diameter_sq / 4 - 1))
