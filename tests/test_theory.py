"""The paper's theory against the code, on problems with closed-form answers (sections 3 to 5,
appendix).

Every check compares the library with something computed another way: numpy float64 weights
from independently reproduced samples, Gaussian closed forms (completing the square), numerical
quadrature, or the library's own estimators against their large-N limits. Rollouts are pure JAX
(``Planner(rollout=...)``), so no MJX program is compiled; five planners are built in all and
reused through module-scoped fixtures (plus one small jitted estimator), with their continuous
hyperparameters (temperature,
step size, tolerance, sigma) changed through the state, which does not recompile.

Problems:

- QUAD: an unconstrained quadratic ``f(u) = 1/2 u^T Q u + c^T u`` in m = T * nu = 4 * 2 = 8
  dimensions (Q with eigenvalues 0.5 .. 6, a random rotation), rolled out as one matrix
  product. Feasibility is the box ``|u_i| <= 6`` for the tilt / free-energy / Theorem 1 /
  curvature tests, which sample within 1.5 of 0 with sigma <= 0.9, where no sample leaves it
  (asserted: acceptance 1); the MPPI identity test's planner uses ``u_i >= -0.25`` instead,
  which rejects about 60 % of its samples, the cheaper ones.
- BOX: Theorem 2's bounded set, one decision (T = nu = 1), C = [-1, 1] (``control_bounds=
  "reject"``), sigma = 0.8, so ``D^2 = 2^2 / 0.64 = 6.25 < 12`` and the cost a tilted double well.
- LQR: the paper's double integrator with the pure-JAX linear rollout of
  ``scripts/lqr_linear_rollout.py``; its QP is built here in closed form from A and B (equal to
  ``baselines.lqr_qp``, tests/test_qp.py: f* = 8.58375 either way).
"""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.special import logsumexp

from mjx_mppi import Planner, Settings, load_task, make_task
from mjx_mppi.baselines._baselines import LqrQp, solve_qp
from mjx_mppi.core import _free_energy as fe
from mjx_mppi.core._families import GaussianFamily
from mjx_mppi.core._step_size import (
    curvature_estimate,
    diameter_lipschitz_bound,
    lipschitz_constant,
)
from mjx_mppi.sim._rollout import CONTROL_BOUND, Rollout

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from lqr_linear_rollout import make_linear_rollout  # noqa: E402 - after sys.path

T, NU = 4, 2
M = T * NU
BOX = 6.0
_rng = np.random.default_rng(20240607)
_V = np.linalg.qr(_rng.standard_normal((M, M)))[0]
Q = _V @ np.diag(np.geomspace(0.5, 6.0, M)) @ _V.T
Q = 0.5 * (Q + Q.T)
U_OPT = _rng.uniform(-0.5, 0.5, M)  # argmin f, well inside the box
C = -Q @ U_OPT
F0_MIN = 0.5 * C @ U_OPT  # min f = f(U_OPT) = -1/2 c^T Q^-1 c (Q^-1 c = -U_OPT)
# A per-step, per-actuator sigma (T, nu): a broadcasting slip between steps or actuators shows.
SIGMA_STEP = np.array([[0.25, 0.35], [0.3, 0.4], [0.2, 0.45], [0.3, 0.3]])
N_BIG = 20000

TWO_SLIDES = """
<mujoco><option timestep="1" gravity="0 0 0"/>
  <worldbody>
    <body name="a"><joint name="x" type="slide" axis="1 0 0"/>
    <geom type="sphere" size="0.1" mass="1"/></body>
    <body name="b"><joint name="y" type="slide" axis="0 1 0"/>
    <geom type="sphere" size="0.1" mass="1"/></body>
  </worldbody>
  <actuator><motor name="ux" joint="x"/><motor name="uy" joint="y"/></actuator>
</mujoco>"""

ONE_SLIDE_BOX = """
<mujoco><option timestep="1" gravity="0 0 0"/>
  <worldbody><body name="a"><joint name="x" type="slide" axis="1 0 0"/>
  <geom type="sphere" size="0.1" mass="1"/></body></worldbody>
  <actuator><motor name="u" joint="x" ctrllimited="true" ctrlrange="-1 1"/></actuator>
</mujoco>"""


def _rollout_of(cost_fn, horizon, nu, nq, lower, upper):
    """A batched pure-JAX rollout ``(N, T, nu) -> Rollout`` of a cost of the flattened controls,
    feasible iff every control is in [lower, upper] (the planner's CONTROL_BOUND rule)."""

    def rollout(controls, qpos0, qvel0):
        n = controls.shape[0]
        u = controls.reshape(n, -1)
        cost = cost_fn(u)
        out = ((u < lower) | (u > upper)).any(axis=1)
        zeros = jnp.zeros((n, horizon + 1, nq), controls.dtype)
        return Rollout(
            qpos=zeros,
            qvel=zeros,
            controls=controls,
            body_pos=jnp.zeros((n, horizon + 1, 3), controls.dtype),
            obstacle_distance=jnp.full((n,), jnp.inf, controls.dtype),
            cost=cost,
            violation=out.astype(jnp.int32) * CONTROL_BOUND,
            feasible=~out,
        )

    return rollout


def quad_cost_jax(u):
    q, c = jnp.asarray(Q, u.dtype), jnp.asarray(C, u.dtype)
    return 0.5 * jnp.einsum("ni,ij,nj->n", u, q, u) + u @ c


def quad_cost_np(u):
    """f(u) in float64 for u (N, m)."""
    return 0.5 * np.einsum("ni,ij,nj->n", u, Q, u) + u @ C


# ---- closed forms of the Gaussian tilt (appendix): N(mu, Sigma) tilted by exp(-f/tau) ----------


def tilt(mu, sigma_sq, tau):
    """(mean, covariance) of rho_mu ∝ N(mu, Sigma) exp(-f/tau): precision Sigma^-1 + Q/tau."""
    precision = np.diag(1.0 / sigma_sq) + Q / tau
    cov = np.linalg.inv(precision)
    return cov @ (mu / sigma_sq - C / tau), cov


def log_partition(mu, sigma_sq, tau):
    """log E_N(mu, Sigma)[exp(-f/tau)] by completing the square (Sigma diagonal)."""
    precision = np.diag(1.0 / sigma_sq) + Q / tau
    b = mu / sigma_sq - C / tau
    _, logdet = np.linalg.slogdet(np.eye(M) + sigma_sq[:, None] * Q / tau)
    return -0.5 * logdet + 0.5 * b @ np.linalg.solve(precision, b) - 0.5 * mu @ (mu / sigma_sq)


def exact_F(mu, sigma_sq, tau):
    """F(mu) = -tau log E[exp(-f/tau)], eq. (reduced_theta), for the unconstrained quadratic."""
    return -tau * log_partition(mu, sigma_sq, tau)


# ---- fixtures ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quad_task():
    return make_task(mujoco.MjModel.from_xml_string(TWO_SLIDES), horizon=T, body="a")


@pytest.fixture(scope="module")
def quad_planner(quad_task):
    """N = 20000 antithetic, constant ("fixed") step read from the state, weights in the trace."""
    config = Settings().replace(
        num_samples=N_BIG,
        iterations=8,
        temperature=1.0,
        sigma=0.3,
        step_size="fixed",
        eta=1.0,
        logged_samples=2,
        seed=0,
    )
    return Planner(quad_task, config, rollout=_rollout_of(quad_cost_jax, T, NU, 2, -BOX, BOX))


def configure(state, *, sigma=None, **hyper):
    """The state with another family sigma (T, nu) and/or hyperparameters (no recompilation)."""
    if sigma is not None:
        state = state._replace(family=GaussianFamily.make(sigma, T, NU, antithetic=True))
    if hyper:
        state = state._replace(
            hyper=state.hyper._replace(
                **{k: jnp.asarray(v, state.hyper.temperature.dtype) for k, v in hyper.items()}
            )
        )
    return state


def reproduced_samples(state, num_samples):
    """The samples an update draws, rebuilt independently of GaussianFamily.sample: the key split
    of ``Planner._update`` (key, sample_key, log_key), N/2 standard normals, antithetic +-."""
    _, sample_key, _ = jax.random.split(state.key, 3)
    half = np.asarray(
        jax.random.normal(sample_key, (num_samples // 2, *state.theta.shape)), np.float64
    )
    eps = np.concatenate([half, -half])
    mu = np.asarray(state.theta, np.float64)
    sigma = np.sqrt(np.asarray(state.family.covariance(state.theta), np.float64))
    return mu + sigma * eps


# ---- the MPPI identity ---------------------------------------------------------------------------


IDENTITY_LOWER = (
    -0.25
)  # the identity planner's feasible set: u_i >= -0.25, cutting into the cheap side


@pytest.fixture(scope="module")
def identity_planner(quad_task):
    """N = 4096 antithetic, feasible iff every u_i >= -0.25: about 60 % of the samples around the
    identity test's mean are infeasible, and those are the cheaper ones (toward U_OPT)."""
    config = Settings().replace(
        num_samples=4096,
        iterations=1,
        temperature=1.0,
        sigma=0.3,
        step_size="fixed",
        eta=1.0,
        seed=0,
    )
    return Planner(
        quad_task, config, rollout=_rollout_of(quad_cost_jax, T, NU, 2, IDENTITY_LOWER, np.inf)
    )


@pytest.mark.parametrize("tau", [0.3, 1.0, 5.0])
def test_update_is_the_relaxed_mppi_weighted_mean(identity_planner, tau):
    """eq. (relaxed_mppi_exact) / (mppi_exact_update): mu <- (1-eta) mu + eta sum_j wbar_j u_j,
    wbar ∝ exp(-f/tau) on the feasible samples only, for eta = 1 and 0.4, per-step sigma (T, nu).

    Reference: float64 numpy from samples rebuilt from the key (not the family's sampler), the
    cost evaluated in numpy (not the rollout) and feasibility from the bound. Tolerance 1e-4 in
    units of sigma. The test
    checks it can fail: the same update without the feasibility mask, and with the step scaled
    by tau or 1/tau (P = Sigma or Sigma tau^2 instead of Sigma/tau, identical at tau = 1 only),
    land over 100x the tolerance away.
    """
    num = identity_planner.sampling.num_samples
    sigma = 1.5 * SIGMA_STEP  # 0.3 .. 0.68
    mu0 = np.full((T, NU), 0.3) + np.linspace(-0.1, 0.1, M).reshape(T, NU)
    for eta in (1.0, 0.4):
        state = configure(
            identity_planner.init(mu0, seed=11), sigma=sigma, temperature=tau, step_size=eta
        )
        new_state, info = identity_planner.update(state)
        u = reproduced_samples(state, num).reshape(num, M)
        feasible = np.all(u >= IDENTITY_LOWER, axis=1)
        assert 0.2 < feasible.mean() < 0.8, feasible.mean()
        cost = quad_cost_np(u)
        log_w = -cost[feasible] / tau
        w = np.exp(log_w - log_w.max())
        w /= w.sum()
        weighted = w @ u[feasible]
        expected = (1.0 - eta) * mu0.reshape(-1) + eta * weighted
        scale = sigma.reshape(-1)
        error = np.abs(np.asarray(new_state.theta, np.float64).reshape(-1) - expected) / scale
        assert error.max() < 1e-4, (eta, error.max())
        # Sensitivity of this check to the mutations it is meant to catch.
        w_all = np.exp(-cost / tau - (-cost / tau).max())
        unmasked = (1.0 - eta) * mu0.reshape(-1) + eta * (w_all / w_all.sum()) @ u
        assert np.abs(unmasked - expected).max() / scale.min() > 1e-2
        if tau != 1.0:
            for factor in (tau, 1.0 / tau):
                scaled = mu0.reshape(-1) + eta * factor * (weighted - mu0.reshape(-1))
                assert np.abs(scaled - expected).max() / scale.min() > 1e-2
        assert float(info.step_size) == pytest.approx(eta)
        assert float(info.acceptance) == pytest.approx(feasible.mean(), abs=1e-6)
        # The stationarity measure of Theorem 1: ||g||_P^2 = g^T (Sigma/tau) g with
        # g = -tau Sigma^-1 (sum_j wbar_j u_j - mu) (eq. grad_F_theta_2).
        drift = weighted - mu0.reshape(-1)
        grad_norm = np.sqrt(tau * np.sum(drift**2 / sigma.reshape(-1) ** 2))
        assert float(info.grad_norm) == pytest.approx(grad_norm, rel=1e-4)
        # F_hat = -tau (logsumexp(log w) - log N) over all N samples (infeasible: w = 0).
        f_hat = -tau * (logsumexp(log_w) - np.log(num))
        assert float(info.free_energy) == pytest.approx(f_hat, rel=1e-5, abs=1e-4 * tau)


# ---- the sampled update against the Gaussian tilt
# --------------------------------------------------


def test_sampled_update_matches_the_closed_form_gaussian_tilt(quad_planner):
    """At N = 20000 (antithetic), eta = 1, tau = 1, per-step sigma: the updated mean against
    E_rho[u] = (Sigma^-1 + Q/tau)^-1 (Sigma^-1 mu - c/tau), and the weighted covariance of the
    samples (with the planner's own weights, from the trace) against (Sigma^-1 + Q/tau)^-1.

    Errors in the Sigma^-1 metric: mean ||Sigma^-1/2 (mu_1 - E_rho u)||; covariance
    ||Sigma^-1/2 (Cov_hat - Cov_rho) Sigma^-1/2||_F. Monte Carlo scale (ESS ~ 8300):
    sqrt(tr(whitened
    Cov_rho) / ESS) ~ sqrt(6 / 8300) ~ 0.03 for the mean
    and ~ sqrt(2 m^2 / ESS) * 0.7 ~ 0.09 for the covariance. Thresholds
    0.08 and 0.15. A frozen mean scores ||Sigma^-1/2 (mu_0 - E_rho u)|| = 0.883 (computed below)
    and fails by 11x; the untilted covariance Sigma (uniform weights, e.g. weights that ignore
    the cost) scores ||I - Sigma^-1/2 Cov_rho Sigma^-1/2||_F = 0.668 and fails by 4.5x.
    """
    tau = 1.0
    mu0 = np.array([[0.5, -0.5], [0.3, 0.0], [-0.4, 0.2], [0.0, 0.6]])
    state = configure(
        quad_planner.init(mu0, seed=5), sigma=SIGMA_STEP, temperature=tau, step_size=1.0
    )
    new_state, info = quad_planner.update(state)
    assert float(info.acceptance) == 1.0  # unconstrained in effect
    sigma_sq = SIGMA_STEP.reshape(-1) ** 2
    root = np.sqrt(sigma_sq)
    mean, cov = tilt(mu0.reshape(-1), sigma_sq, tau)

    frozen = np.linalg.norm((mu0.reshape(-1) - mean) / root)
    error = np.linalg.norm((np.asarray(new_state.theta, np.float64).reshape(-1) - mean) / root)
    assert frozen == pytest.approx(0.883, abs=1e-3)
    assert error < 0.08 < frozen / 11, (error, frozen)

    u = reproduced_samples(state, N_BIG).reshape(N_BIG, M)
    w = np.asarray(info.weights, np.float64)
    assert w.shape == (N_BIG,) and w.sum() == pytest.approx(1.0, abs=1e-5)
    centred = u - w @ u
    cov_hat = (centred * w[:, None]).T @ centred
    whiten = 1.0 / np.sqrt(np.outer(sigma_sq, sigma_sq))
    cov_error = np.linalg.norm((cov_hat - cov) * whiten)
    untilted = np.linalg.norm(np.eye(M) - cov * whiten)
    assert cov_error < 0.15 < untilted / 4.4, (cov_error, untilted)
    # The library's own estimate (step_size.curvature_estimate's input) is this same covariance.
    np.testing.assert_allclose(
        np.asarray(fe.tilted_covariance(info.weights, jnp.asarray(u, jnp.float32))),
        cov_hat,
        atol=2e-5,
    )


def test_free_energy_estimate_matches_the_closed_form(quad_planner):
    """info.free_energy (F_hat) against F(mu) = -tau log E[exp(-f/tau)] in closed form
    (log-det and quadratic terms), N = 20000.

    Tolerance from the closed form too: the delta-method standard error of F_hat is
    tau sqrt(chi2 / N) with chi2 = E[w^2]/E[w]^2 - 1 = exp(log Z(tau/2) - 2 log Z(tau)) - 1
    (for i.i.d. samples; antithetic pairs only reduce it here), plus the bias tau chi2 / (2N).
    Asserted within 5 standard errors + bias. Dropping the log N term would be off by
    tau log N ~ 10 tau; the flipped weight exponent by O(f).
    """
    for tau, mu in ((0.5, np.full(M, 0.3)), (1.0, np.linspace(-0.6, 0.6, M)), (3.0, -U_OPT)):
        state = configure(
            quad_planner.init(mu.reshape(T, NU), seed=7), sigma=SIGMA_STEP, temperature=tau
        )
        _, info = quad_planner.update(state)
        sigma_sq = SIGMA_STEP.reshape(-1) ** 2
        exact = exact_F(mu, sigma_sq, tau)
        # E[w^2] = E[exp(-f/(tau/2))]: the partition function at half the temperature.
        chi2 = (
            np.exp(log_partition(mu, sigma_sq, tau / 2) - 2 * log_partition(mu, sigma_sq, tau))
            - 1.0
        )
        tolerance = 5 * tau * np.sqrt(chi2 / N_BIG) + tau * chi2 / (2 * N_BIG)
        assert abs(float(info.free_energy) - exact) < tolerance, (
            tau,
            float(info.free_energy),
            exact,
            tolerance,
        )
        assert tolerance < 0.05 * max(1.0, abs(exact)), tolerance  # the check is not vacuous


# ---- Theorem 1
# -------------------------------------------------------------------------------------


def test_lipschitz_constant_is_the_sup_of_the_whitened_tilt_covariance():
    """L_Sigma from the library (step_size.lipschitz_constant) against Theorem 1's definition on
    the unconstrained quadratic with a per-step Sigma: the sup of
    ||I - Sigma^-1/2 Cov_rho Sigma^-1/2|| with Cov_rho the closed-form tilt covariance. (The
    descent it guarantees is checked on the library's sampled iteration below.)"""
    sigma_sq, tau = (2.0 * SIGMA_STEP.reshape(-1)) ** 2, 0.5
    cov = tilt(np.zeros(M), sigma_sq, tau)[1]
    whitened = cov / np.sqrt(np.outer(sigma_sq, sigma_sq))
    sup_norm = np.abs(np.linalg.eigvalsh(np.eye(M) - whitened)).max()
    L = float(lipschitz_constant(jnp.asarray(Q), jnp.asarray(sigma_sq), tau))
    assert L == pytest.approx(sup_norm, rel=1e-5) and 0.3 < L < 0.95, L


def test_theorem_1_sampled_iteration_descends_and_diverges_beyond_2_over_L(quad_planner):
    """The planner's sampled iteration (N = 20000, fixed eta from the state, sigma = 2 x the
    per-step sigma, L = 0.80): the exact (closed-form) F of its iterates, started 1.56 tau above
    min F, is non-increasing for eta = 1/L and 1.5/L up to 2e-3 tau (the Monte Carlo floor: a
    whitened error of sqrt(m / ESS) ~ 0.036 in the mean costs ~ L delta^2 / 2 ~ 6e-4 tau) and
    ends within 1 % of min F after 8 iterations. For eta = 3/L, started 0.02 sigma
    off the minimiser along the stiffest direction, the distance grows by |1 - 3| = 2 per
    iteration and F's excess by ~4x (asserted > 300x).
    Along the way the variational bound F_hat >= min f0 (a weighted average of the sample
    weights cannot beat the best sample) and exact F >= min F = min f0 + (tau/2) logdet(I +
    Sigma Q / tau) (the value at the minimiser of f, where grad F = 0)."""
    tau = 1.0
    sigma = 2.0 * SIGMA_STEP
    sigma_sq = sigma.reshape(-1) ** 2
    L = float(lipschitz_constant(jnp.asarray(Q), jnp.asarray(sigma_sq), tau))
    F_min = exact_F(U_OPT, sigma_sq, tau)
    assert F_min == pytest.approx(
        F0_MIN + 0.5 * tau * np.linalg.slogdet(np.eye(M) + sigma_sq[:, None] * Q / tau)[1]
    )
    mu0 = U_OPT.reshape(T, NU) + 0.6 * np.sign(np.linspace(-1, 1, M)).reshape(T, NU)
    for eta in (1.0 / L, 1.5 / L):
        state = configure(
            quad_planner.init(mu0, seed=21), sigma=sigma, temperature=tau, step_size=eta
        )
        values = [exact_F(mu0.reshape(-1), sigma_sq, tau)]
        for _ in range(8):
            state, info = quad_planner.update(state)
            assert float(info.acceptance) == 1.0 and float(info.free_energy) >= F0_MIN
            values.append(exact_F(np.asarray(state.theta, np.float64).reshape(-1), sigma_sq, tau))
        values = np.array(values)
        assert np.all(values >= F_min - 1e-6)
        assert np.all(np.diff(values) <= 2e-3 * tau), (eta * L, values - F_min)
        assert values[-1] - F_min < 0.01 * (values[0] - F_min), (eta * L, values - F_min)
        assert values[0] - F_min > 1.5 * tau

    root = np.sqrt(sigma_sq)
    _, vectors = np.linalg.eigh(root[:, None] * Q * root[None, :])
    start = U_OPT + 0.02 * root * vectors[:, -1]
    state = configure(
        quad_planner.init(start.reshape(T, NU), seed=22),
        sigma=sigma,
        temperature=tau,
        step_size=3.0 / L,
    )
    distance = [np.linalg.norm((start - U_OPT) / root)]
    values = [exact_F(start, sigma_sq, tau)]
    for _ in range(6):
        state, info = quad_planner.update(state)
        mu = np.asarray(state.theta, np.float64).reshape(-1)
        distance.append(np.linalg.norm((mu - U_OPT) / root))
        values.append(exact_F(mu, sigma_sq, tau))
        assert float(info.free_energy) >= F0_MIN
    assert distance[-1] > 30 * distance[0], distance
    assert values[-1] - F_min > 300 * (values[0] - F_min), values


def test_variational_bound_on_the_closed_form():
    """F(mu) >= min f0 for every mu, temperature and covariance (the bound behind eq.
    variational_identity), with equality approached as tau -> 0 at the minimiser."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        mu = rng.uniform(-3, 3, M)
        sigma_sq = rng.uniform(0.01, 2.0, M)
        tau = float(np.exp(rng.uniform(np.log(0.01), np.log(10))))
        assert exact_F(mu, sigma_sq, tau) >= F0_MIN - 1e-9
    # At the minimiser the gap is (tau/2) logdet(I + Sigma Q / tau) ~ tau log(1/tau) -> 0.
    gaps = np.array(
        [exact_F(U_OPT, np.full(M, 0.1), tau) - F0_MIN for tau in (1.0, 0.1, 0.01, 0.001)]
    )
    assert np.all(np.diff(gaps) < 0) and gaps[-1] > 0 and gaps[-1] < 0.03, gaps


# ---- curvature estimate
# -------------------------------------------------------------------------------


def test_the_local_lipschitz_diagnostic_weighs_only_the_feasible_samples(quad_planner):
    """``Planner.local_lipschitz`` is the curvature estimate of the constrained tilt: with the
    mean half a sigma inside the box edge in one decision, about a third of the batch leaves
    the box, and the diagnostic equals the estimate from the same samples weighted with the
    feasibility mask, not the unmasked one (which differs by more than ten times the
    tolerance)."""
    sigma, tau = 0.6, 100.0  # a flat tilt: the box, not the cost, shapes the weighted covariance
    mean = U_OPT.copy()
    mean[0] = BOX - 0.3
    state = configure(
        quad_planner.init(mean.reshape(T, NU), seed=4),
        sigma=np.full((T, NU), sigma),
        temperature=tau,
    )
    u = reproduced_samples(state, N_BIG)
    flat = u.reshape(N_BIG, -1)
    cost, feasible = quad_cost_np(flat), np.all(np.abs(flat) <= BOX, axis=1)
    assert 0.2 < feasible.mean() < 0.8

    def estimate(mask):
        weights = fe.normalized_weights(fe.log_weights(jnp.asarray(cost), jnp.asarray(mask), tau))
        samples = jnp.asarray(u, jnp.float32)
        return float(curvature_estimate(weights, samples, jnp.full((T, NU), sigma**2)))

    masked, unmasked = estimate(feasible), estimate(np.ones_like(feasible))
    assert abs(masked - unmasked) > 0.02
    assert float(quad_planner.local_lipschitz(state)) == pytest.approx(masked, abs=2e-3)


def test_curvature_estimate_matches_the_closed_form_lipschitz_constant(quad_planner):
    """For the unconstrained quadratic with Sigma = sigma^2 I the tilted covariance is exact, so
    L_hat -> 1 - tau / (tau + sigma^2 lambda_max(Q)) (appendix) as N grows. At N = 20000 the
    extreme eigenvalue of the whitened weighted covariance (eigenvalues 1/(1 + sigma^2 lambda/tau)
    in (0.2, 0.95)) has a Monte Carlo error of ~ e_min sqrt(2 m / ESS) ~ 0.01; tolerance 0.04.
    The two settings differ in L by 0.4, so an estimate ignoring sigma or tau fails one; the
    unwhitened covariance would give |1 - sigma^2 e| ~ 1."""
    for sigma, tau in ((0.6, 0.5), (0.3, 1.0)):
        state = configure(
            quad_planner.init(U_OPT.reshape(T, NU), seed=9),
            sigma=np.full((T, NU), sigma),
            temperature=tau,
        )
        _, info = quad_planner.update(state)
        assert float(info.acceptance) == 1.0
        closed = 1.0 - tau / (tau + sigma**2 * np.linalg.eigvalsh(Q)[-1])
        u = reproduced_samples(state, N_BIG)
        estimate = float(
            curvature_estimate(
                info.weights, jnp.asarray(u, jnp.float32), jnp.full((T, NU), sigma**2)
            )
        )
        assert estimate == pytest.approx(closed, abs=0.04), (sigma, tau, estimate, closed)
        # The planner's diagnostic draws the same batch from the same key.
        assert float(quad_planner.local_lipschitz(state)) == pytest.approx(estimate, abs=1e-4)
    low, high = (
        1.0 - t / (t + s**2 * np.linalg.eigvalsh(Q)[-1]) for s, t in ((0.6, 0.5), (0.3, 1.0))
    )
    assert low - high > 0.3


# ---- self-normalised gradient bias (Remark 1)
# ------------------------------------------------------------


def _gaussian_tilt_1d(mu, s2, a, tau):
    """(log E_N(mu, s2)[exp(-a u^2 / (2 tau))], tilted mean) in one dimension."""
    k = 1.0 + a * s2 / tau
    return -0.5 * np.log(k) - a * mu**2 / (2 * tau * k), mu / k


def test_self_normalised_gradient_bias_shrinks_like_one_over_n():
    """Remark 1: the self-normalised estimate grad F_hat = -tau sum_j wbar_j score(u_j) is biased,
    with bias O(1/N). One dimension, f = u^2 / 2, N(mu = 2, 1), tau = 1, i.i.d. samples, the
    estimate from the library (family sample and score, log_weights, normalized_weights,
    gradient). The delta method gives the limit
    N * bias -> (tau / sigma^2) E[w^2 (u - m_1)] / E[w]^2 = (tau / sigma^2) (Z_2 / Z_1^2)(m_2 - m_1)
    with Z_k, m_k the partition function and mean of the tilt at temperature tau / k: here
    (2 / sqrt(3)) e^(2/3) (2/3 - 1) = -0.7497.

    Mean over 2^14 seeds per N. To resolve a bias of 0.003 at N = 256 with that many seeds, the
    first-order (delta-method) term of the ratio, tau [(A - a)/b - a (B - b)/b^2] with A, B the
    sample means of w * score and w and a = E[w score], b = E[w] in closed form, is added to
    each estimate: it has mean exactly zero, so the mean is unchanged, and it cancels the O(1/sqrt
    N)
    fluctuation, leaving an O(1/N) one (standard error of N * bias ~ 0.01). Asserted: N * bias
    within 5 % of the limit at N = 64 and 256 and 15 % at N = 16 (O(1/N^2) terms), and bias(16)
    / bias(256) > 12 (16 for exact
    1/N). A frozen or wrong-exponent estimator has an O(1) error instead; an unbiased one, 0."""
    mu, sigma, tau = 2.0, 1.0, 1.0
    family = GaussianFamily.make(sigma, 1, 1, antithetic=False)
    theta = jnp.full((1, 1), mu, jnp.float32)
    log_z1, m1 = _gaussian_tilt_1d(mu, sigma**2, 1.0, tau)
    log_z2, m2 = _gaussian_tilt_1d(mu, sigma**2, 2.0, tau)
    exact = tau * (mu - m1) / sigma**2
    limit = tau / sigma**2 * np.exp(log_z2 - 2 * log_z1) * (m2 - m1)
    assert limit == pytest.approx(-0.7497, abs=1e-4)
    b = np.exp(log_z1)  # E[w], w = exp(-u^2 / (2 tau))
    a = b * (m1 - mu) / sigma**2  # E[w score] = E[w] E_rho[score]

    def estimates(keys, num_samples):
        def one(key):
            u = family.sample(theta, key, num_samples)
            cost = 0.5 * u[:, 0, 0] ** 2
            score = family.score(theta, u)
            weights = fe.normalized_weights(fe.log_weights(cost, jnp.ones(num_samples, bool), tau))
            estimate = fe.gradient(weights, score, tau)[0, 0]
            w = jnp.exp(-cost / tau)
            big_a, big_b = jnp.mean(w * score[:, 0, 0]), jnp.mean(w)
            return estimate + tau * ((big_a - a) / b - a * (big_b - b) / b**2)

        return jax.vmap(one)(keys)

    run = jax.jit(estimates, static_argnums=1)
    scaled_bias = {}
    for num_samples in (16, 64, 256):
        values = np.asarray(
            run(jax.random.split(jax.random.key(100 + num_samples), 2**14), num_samples), np.float64
        )
        scaled_bias[num_samples] = num_samples * (values.mean() - exact)
    for num_samples, tolerance in ((16, 0.15), (64, 0.05), (256, 0.05)):
        assert scaled_bias[num_samples] == pytest.approx(limit, rel=tolerance), scaled_bias
    assert (scaled_bias[16] / 16) / (scaled_bias[256] / 256) > 12, scaled_bias


# ---- Theorem 2: the unit step on a bounded set
# --------------------------------------------------------------

BOX_SIGMA, BOX_TAU = 0.8, 0.5
GRID = np.linspace(-1.0, 1.0, 40001)


def double_well(u):
    """A tilted double well centred at 0.5: minima near -0.17 and 1.17, the right (lower) one
    outside C = [-1, 1], so the constraint is active: the cheapest samples are infeasible."""
    return 4.0 * ((u - 0.5) ** 2 - 0.45) ** 2 - 0.4 * (u - 0.5)


def box_F_and_mean(mu):
    """(F(mu), E_rho[u]) on C = [-1, 1] by quadrature (trapezoid on 40001 points, float64)."""
    log_density = -0.5 * (GRID - mu) ** 2 / BOX_SIGMA**2 - double_well(GRID) / BOX_TAU
    shift = log_density.max()
    density = np.exp(log_density - shift)
    z = np.trapezoid(density, GRID)
    log_z = np.log(z) + shift - 0.5 * np.log(2 * np.pi * BOX_SIGMA**2)
    return -BOX_TAU * log_z, np.trapezoid(GRID * density, GRID) / z


@pytest.fixture(scope="module")
def box_planner():
    task = make_task(
        mujoco.MjModel.from_xml_string(ONE_SLIDE_BOX), horizon=1, body="a", control_bounds="reject"
    )
    config = Settings().replace(
        num_samples=N_BIG,
        iterations=12,
        temperature=BOX_TAU,
        sigma=BOX_SIGMA,
        step_size="diameter",
        seed=1,
    )
    rollout = _rollout_of(lambda u: double_well(u[:, 0]), 1, 1, 1, -1.0, 1.0)
    return Planner(task, config, rollout=rollout)


def test_theorem_2_unit_step_descends_when_the_diameter_is_small(box_planner):
    """D_{Sigma^-1}^2 = (2 / 0.8)^2 = 6.25 < 12, so L_Sigma <= max(1, D^2/4 - 1) = 1 and the
    'diameter' policy takes the unit step, i.e. classical MPPI, which Theorem 2 makes a descent
    method. The cost is a non-convex double well whose lower minimum lies outside C, so the
    constraint is active (about 25 % of the samples are rejected at the iterates), and only the
    bound on C gives L_Sigma.

    Asserted: (a) the policy's L and eta (1 and 1); (b) the exact iteration mu <- E_rho[u]
    (quadrature over C) decreases F monotonically from 9 starts; (c) along the planner's sampled
    iteration from mu = -1.5 (N = 20000, ESS ~ 10^4), the quadrature F of the iterates never
    rises by more than 2e-3 (the Monte Carlo error of the mean, ~0.4 / sqrt(ESS) = 0.004, times
    |F'| < 0.3 near the fixed point, plus the curvature term), falls by over
    0.1 in total, and the iteration's F_hat matches the quadrature F (over C, i.e.
    with the feasibility mask) at each iterate within 0.02 (standard error ~0.004).
    Dropping the mask or the -1 in the bound fails (c) or (a)."""
    assert box_planner.lipschitz == pytest.approx(1.0)
    assert diameter_lipschitz_bound([-1.0], [1.0], [BOX_SIGMA**2]) == 1.0
    assert (2.0 / BOX_SIGMA) ** 2 < 12

    for start in np.linspace(-2.0, 2.0, 9):
        mu, (F, _) = start, box_F_and_mean(start)
        for _ in range(30):
            mu = box_F_and_mean(mu)[1]  # eta = 1: eq. (mppi_exact_expectation)
            F_next = box_F_and_mean(mu)[0]
            assert F_next <= F + 1e-12, (start, F, F_next)
            F = F_next

    state, d = box_planner.optimize(box_planner.init(np.full((1, 1), -1.5)))
    assert (
        int(state.iteration) == 12
        and np.all(np.asarray(d.step_size) == 1.0)
        and np.all(np.asarray(d.status) == 0)
    )
    means = np.append(np.asarray(d.mean, np.float64).reshape(-1), float(state.theta[0, 0]))
    values = np.array([box_F_and_mean(mu)[0] for mu in means])
    assert np.all(np.diff(values) <= 2e-3), values
    assert values[0] - values[-1] > 0.1, values
    np.testing.assert_allclose(np.asarray(d.free_energy, np.float64), values[:-1], atol=0.02)


def test_stopping_rule_stops_at_the_first_iterate_below_the_tolerance(box_planner):
    """Algorithm 1's rule ||grad F_hat||_P <= tolerance inside ``optimize``. With tolerance 0 all
    K = 12 iterations run; with the tolerance set to a value the full run reaches at iteration j
    (the first below half the initial norm), the same seed stops right after iteration j:
    state.iteration = j + 1 < K, converged, the last norm <= tol and every earlier one above it,
    the iterates equal to the full run's."""
    start = box_planner.init(np.full((1, 1), -1.5), seed=4)
    full_state, full = box_planner.optimize(configure(start, tolerance=0.0))
    norms = np.asarray(full.grad_norm)
    assert int(full_state.iteration) == 12 and not bool(full_state.converged)
    below = np.flatnonzero(norms < 0.5 * norms[0])
    assert below.size and 0 < below[0] < 11, norms
    j = int(below[0])
    tolerance = float(norms[j])
    stopped_state, stopped = box_planner.optimize(configure(start, tolerance=tolerance))
    ran = int(stopped_state.iteration)
    assert ran == j + 1 < 12 and bool(stopped_state.converged)
    got = np.asarray(stopped.grad_norm)
    assert got[ran - 1] <= tolerance and np.all(got[: ran - 1] > tolerance)
    np.testing.assert_array_equal(np.asarray(stopped.mean)[:ran], np.asarray(full.mean)[:ran])
    assert np.all(got[ran:] == 0)  # unfilled rows


# ---- the adaptive step on the paper's LQR
# ------------------------------------------------------------------


def closed_form_lqr_qp(task):
    """The double integrator's stacked QP (as baselines.lqr_qp builds it from rollouts):
    x_t = A^t x_0 + sum_j A^(t-1-j) B u_j, cost sum_t |x_t|^2 + |u_t|^2 = 1/2 u'Qu + c'u + b'b."""
    A, B = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([0.5, 1.0])
    horizon, x0 = task.horizon, np.concatenate([task.qpos0, task.qvel0])
    Mx, b = np.zeros((2 * horizon, horizon)), np.zeros(2 * horizon)
    for t in range(1, horizon + 1):
        b[2 * (t - 1) : 2 * t] = np.linalg.matrix_power(A, t) @ x0
        for j in range(t):
            Mx[2 * (t - 1) : 2 * t, j] = np.linalg.matrix_power(A, t - 1 - j) @ B
    Qx = 2.0 * (Mx.T @ Mx + np.eye(horizon))
    return LqrQp(
        Mx,
        b,
        Qx,
        2.0 * Mx.T @ b,
        float(b @ b),
        np.full(horizon, -1.0),
        np.full(horizon, 1.0),
        np.tile([-5.0, -1.0], horizon),
        np.tile([5.0, 1.0], horizon),
        horizon,
        1,
    )


def test_adaptive_step_converges_on_the_lqr():
    """step_size='adaptive' (eta = clip(1 / L_hat, 0.1, 20) per iteration) on the paper's
    constrained LQR, N = 256, sigma = 0.1, tau = 0.1, from u = 0, K = 40: the final mean is
    feasible and its QP cost is within 0.3 of the CVXPY optimum f* = 8.584. A step of 0 stays at
    u = 0, gap 53.9; the rollout's cost is the
    QP objective
    (checked). The step reported is the policy's, from the L_hat reported."""
    task = load_task("double_integrator")
    qp = closed_form_lqr_qp(task)
    rollout = make_linear_rollout(task, qp)
    probe = np.random.default_rng(0).uniform(-1, 1, (4, task.horizon, 1))
    costs = np.asarray(
        rollout(
            jnp.asarray(probe, jnp.float32),
            jnp.asarray(task.qpos0, jnp.float32),
            jnp.asarray(task.qvel0, jnp.float32),
        ).cost
    )
    np.testing.assert_allclose(costs, [qp.objective(p) for p in probe], rtol=1e-5)
    _, f_star = solve_qp(qp)
    assert f_star == pytest.approx(8.58375, abs=1e-3)
    config = Settings().replace(
        num_samples=256, iterations=40, temperature=0.1, sigma=0.1, step_size="adaptive", seed=0
    )
    planner = Planner(task, config, rollout=rollout)
    state, d = planner.optimize(planner.init())
    mu = np.asarray(state.theta, np.float64)
    gap = qp.objective(mu) - f_star
    assert qp.objective(np.zeros(task.horizon)) - f_star > 50
    assert qp.is_feasible(mu, tol=1e-6) and gap < 0.3, gap
    np.testing.assert_allclose(
        np.asarray(d.step_size),
        np.clip(1.0 / np.asarray(d.lipschitz_estimate), 0.1, 20.0),
        rtol=1e-5,
    )
