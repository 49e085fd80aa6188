"""Spline knots and the control period (``mjx_mppi.core._splines``, ``Task.control_period``).

The parametrisation is a fixed linear map ``u = B k``; these tests check the map itself against
independent formulas (polynomial reproduction, textbook Catmull-Rom), the planner's use of it
(``zero`` with a knot per step is today's planner bit for bit; L_Sigma and its diameter bound
in knot space against the closed forms on the paper's LQR; the warm start is the spline at the
shifted times) and the control period against a per-step rollout of the held controls. The LQR
planners use the pure-JAX linear rollout (no MJX compile); four MJX programs are compiled.
"""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_mppi import (
    HyperparameterError,
    MpcConfig,
    Planner,
    Settings,
    load_settings,
    load_task,
    run_mpc,
)
from mjx_mppi.core._families import shift_sequence
from mjx_mppi.core._splines import interpolate, make_control_map
from mjx_mppi.sim import make_rollout
from mjx_mppi.sim._rollout import mjx_control_step
from mjx_mppi.tasks._backend import make_data

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from lqr_linear_rollout import make_linear_rollout  # noqa: E402 - after sys.path
from test_theory import closed_form_lqr_qp  # noqa: E402 - the LQR's QP from A and B

SHAPES = [
    (25, 4),
    (25, 8),
    (25, 16),
    (10, 3),
    (13, 5),
    (9, 2),
]  # (T, K): even and uneven knot spacing


# ---- the map u = B k
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("spline", ["zero", "linear", "cubic"])
def test_a_knot_per_step_is_the_identity_and_every_knot_is_a_control(spline):
    assert np.array_equal(make_control_map(spline, 12, 12).basis, np.eye(12))
    for horizon, knots in SHAPES:
        m = make_control_map(spline, knots, horizon)
        # B[t_i] = e_i (so the knot box is the control box) and rows sum to 1 (constants kept).
        assert np.array_equal(m.basis[m.knot_times], np.eye(knots))
        np.testing.assert_allclose(m.basis.sum(axis=1), 1.0, atol=1e-12)
        assert m.knot_times[0] == 0 and np.all(np.diff(m.knot_times) >= 1)
    assert make_control_map("zero", 4, 12).knot_times.tolist() == [
        0,
        3,
        6,
        9,
    ]  # equal hold segments
    assert make_control_map("linear", 4, 12).knot_times.tolist() == [0, 4, 7, 11]  # round(i 11 / 3)


@pytest.mark.parametrize("horizon, knots", SHAPES)
def test_linear_reproduces_lines_and_cubic_reproduces_quadratics_exactly(horizon, knots):
    """Polynomial reproduction, each interpolant to its degree and not one beyond (Catmull-Rom's
    parabolic slopes are exact for quadratics, not cubics; two cubic knots are a line)."""
    t = np.arange(horizon, dtype=np.float64)
    for spline, degree in (("linear", 1), ("cubic", 2 if knots > 2 else 1)):
        m = make_control_map(spline, knots, horizon)
        for d in range(degree + 2):
            p = ((t - 3.0) / horizon) ** d
            error = np.max(np.abs(m.basis @ p[m.knot_times] - p))
            if d <= degree:
                assert error < 1e-12, (spline, d, error)
            else:
                assert error > 1e-4, (spline, d, error)


def test_cubic_is_catmull_rom_on_equally_spaced_knots_and_its_overshoot():
    """Interior segments against the textbook Catmull-Rom matrix form; the overshoot o = 1/8 of
    the midpoint row (-1/16, 9/16, 9/16, -1/16) bounds the controls of knots inside a box, and a
    vertex of the box attains the bound."""
    m = make_control_map("cubic", 5, 13)  # knots every 3 steps
    knots = np.random.default_rng(1).uniform(-1, 1, 5)
    u = m.basis @ knots
    for i in (1, 2):  # segments with both neighbours present
        p0, p1, p2, p3 = knots[i - 1 : i + 3]
        for step in range(3):
            s = step / 3
            textbook = 0.5 * (
                2 * p1
                + (p2 - p0) * s
                + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2
                + (3 * p1 - p0 - 3 * p2 + p3) * s**3
            )
            assert u[3 * i + step] == pytest.approx(textbook, abs=1e-12)
    even = make_control_map("cubic", 5, 9)  # knots every 2 steps: t = 3 is a midpoint
    np.testing.assert_allclose(even.basis[3], [-1 / 16, 9 / 16, 9 / 16, -1 / 16, 0], atol=1e-12)
    assert even.overshoot == pytest.approx(0.125)
    lower, upper = -2.0, 1.0
    for cubic in (even, make_control_map("cubic", 8, 25)):
        inside = np.random.default_rng(2).uniform(lower, upper, (500, cubic.num_knots))
        controls = inside @ cubic.basis.T
        reach = cubic.overshoot * (upper - lower)
        assert controls.max() <= upper + reach + 1e-12 and controls.min() >= lower - reach - 1e-12
        row = np.argmax(np.sum(np.maximum(-cubic.basis, 0), axis=1))
        vertex = np.where(cubic.basis[row] >= 0, upper, lower)
        assert cubic.basis[row] @ vertex == pytest.approx(upper + reach)
    assert (
        make_control_map("linear", 8, 25).overshoot
        == 0
        == make_control_map("zero", 8, 25).overshoot
    )


@pytest.mark.parametrize("spline", ["zero", "linear", "cubic"])
def test_the_warm_start_is_the_spline_at_the_shifted_knot_times(spline):
    """``shift``: k'_i = u(t_i + 1) (u(T-1) beyond the end), the spline re-sampled, not the knot
    array shifted; a polynomial the spline reproduces is shifted exactly as a whole sequence."""
    horizon, knots = 25, 8
    m = make_control_map(spline, knots, horizon)
    k = np.random.default_rng(3).normal(size=(knots, 2))
    u = m.basis @ k
    shifted = np.asarray(m.shift(jnp.asarray(k)))
    np.testing.assert_allclose(shifted, u[np.minimum(m.knot_times + 1, horizon - 1)], atol=1e-6)
    np.testing.assert_allclose(
        shifted,
        interpolate(spline, m.knot_times, k, np.minimum(m.knot_times + 1, horizon - 1)),
        atol=1e-6,
    )
    if spline != "zero":
        assert np.abs(shifted - np.asarray(shift_sequence(jnp.asarray(k)))).max() > 0.1
        t = np.arange(horizon, dtype=np.float64)
        poly = (
            (lambda x: 0.3 - 0.05 * x + 0.004 * x**2)
            if spline == "cubic"
            else (lambda x: 0.3 - 0.05 * x)
        )
        moved = m.basis @ np.asarray(m.shift(jnp.asarray(poly(t)[m.knot_times])))
        # Exact up to the segments that read the last knot, u(T-1) held past the horizon (the
        # cubic's slope at knot K-2 reads it too).
        exact = m.knot_times[-2 if spline == "linear" else -3] + 1
        np.testing.assert_allclose(moved[:exact], poly(t[1 : exact + 1]), atol=1e-6)
        assert np.abs(moved[-1] - poly(t[-1] + 1)) > 1e-3
    per_step = make_control_map(spline, horizon, horizon)
    np.testing.assert_array_equal(per_step.shift(jnp.asarray(u)), shift_sequence(jnp.asarray(u)))


# ---- the planner on the knots: the paper's LQR with the linear rollout
# ----------------------------------------


@pytest.fixture(scope="module")
def lqr():
    task = load_task("double_integrator")
    qp = closed_form_lqr_qp(task)
    return task, qp, make_linear_rollout(task, qp)


@pytest.mark.parametrize("spline", ["zero", "linear", "cubic"])
def test_lipschitz_constant_in_knot_space_is_the_closed_form_on_the_lqr(lqr, spline):
    """``L_Sigma = 1 - tau / (tau + sigma^2 lambda_max(B^T Q B))`` (f0(B k) has Hessian B^T Q B):
    the planner's rule equals it, the curvature estimate from 20000 weighted knot samples at the
    optimum u = 0 from rest at the origin (no constraint active: the tilt is Gaussian) agrees
    with it to 0.03, and it differs
    from the per-step L_Sigma = 0.169 by more than that (the metric is the knots'). The
    diameter rule's bound is max(1, D^2 / 4 - 1) with D^2 = K w^2 / sigma^2 on the knot box."""
    task, qp, rollout = lqr
    sigma, tau, knots = 0.01, 1.0, 4
    config = Settings().replace(
        num_samples=20000,
        iterations=1,
        temperature=tau,
        sigma=sigma,
        step_size="lipschitz",
        knots=knots,
        spline=spline,
    )
    planner = Planner(task, config, rollout=rollout)
    B = planner.control_map.basis
    closed = 1.0 - tau / (tau + sigma**2 * np.linalg.eigvalsh(B.T @ qp.Q @ B)[-1])
    per_step = 1.0 - tau / (tau + sigma**2 * np.linalg.eigvalsh(qp.Q)[-1])
    assert planner.lipschitz == pytest.approx(closed, rel=1e-3)
    assert abs(closed - per_step) > 0.1
    # From rest at the origin u = 0 is the optimum: no linear term, so the weights stay even.
    state = planner.init(np.zeros((task.horizon, 1)), qpos0=[0.0], qvel0=[0.0])
    assert float(planner.local_lipschitz(state)) == pytest.approx(closed, abs=0.03)
    diameter = Planner(
        task,
        Settings().replace(
            num_samples=2,
            iterations=1,
            sigma=sigma,
            step_size="diameter",
            knots=knots,
            spline=spline,
        ),
        rollout=rollout,
    )
    assert diameter.lipschitz == pytest.approx(knots * 2.0**2 / sigma**2 / 4 - 1)


def test_the_planner_lives_on_the_knots_and_warm_starts_along_the_spline(lqr):
    """Samples are knots (K, nu), the rollouts and the plan get ``B k`` (so a cubic mean whose
    knots are inside the box but whose controls overshoot it is infeasible under reject), the
    first mean is the nominal at the knot times, and ``warm_start`` re-samples the spline."""
    task, _, rollout = lqr
    planner = Planner(
        task,
        Settings().replace(
            num_samples=64, iterations=2, sigma=0.05, knots=4, spline="cubic", seed=1
        ),
        rollout=rollout,
    )
    m = planner.control_map
    ramp = np.linspace(-0.5, 0.4, task.horizon)[:, None]
    state = planner.init(ramp)
    np.testing.assert_allclose(np.asarray(state.theta), ramp[m.knot_times], atol=1e-7)
    state, info = planner.update(state)
    assert np.asarray(state.theta).shape == (4, 1) and np.asarray(info.mean).shape == (
        task.horizon,
        1,
    )
    choice = planner.choose(state)
    np.testing.assert_allclose(
        np.asarray(choice.controls), m.basis @ np.asarray(state.theta), atol=1e-6
    )
    warm = planner.warm_start(state)
    np.testing.assert_allclose(
        np.asarray(warm.theta),
        (m.basis @ np.asarray(state.theta))[np.minimum(m.knot_times + 1, task.horizon - 1)],
        atol=1e-6,
    )
    swing = state._replace(
        theta=jnp.asarray([[1.0], [1.0], [-1.0], [-1.0]])
    )  # knots on the box edges
    assert np.abs(m.basis @ np.asarray(swing.theta)).max() > 1.05
    assert not bool(planner.choose(swing).mean_feasible)


# ---- bit for bit: per-step against zero-order hold with a knot per step (MJX)
# --------------------------------


@pytest.mark.e2e
def test_zero_order_hold_with_a_knot_per_step_plans_exactly_as_per_step(di_task):
    """Two receding-horizon steps (K-loop, plan choice of the best sample, warm start) from the
    same seed: every output of ``knots = T, spline = "zero"`` (B = I, a matrix product) equals
    the per-step planner's (no product) bit for bit."""
    config = Settings().replace(num_samples=32, iterations=3, sigma=0.3, seed=5, plan_choice="best")
    outputs = []
    for knots in (None, di_task.horizon):
        planner = Planner(di_task, config.replace(knots=knots))
        state = planner.init()
        first = planner.step(state, np.asarray(state.qpos0), np.asarray(state.qvel0))
        second = planner.step(
            first[1], np.asarray(state.qpos0) + 0.1, np.asarray(state.qvel0) - 0.2
        )
        outputs.append(
            jax.device_get(
                (
                    first[0],
                    first[1].theta,
                    first[2],
                    second[0],
                    second[1].theta,
                    second[1].best_controls,
                    second[2],
                )
            )
        )
    assert planner.control_map.basis is not None
    flat = [jax.tree.leaves(o) for o in outputs]
    assert len(flat[0]) == len(flat[1]) > 20
    for a, b in zip(*flat):
        np.testing.assert_array_equal(a, b)


# ---- the control period
# ---------------------------------------------------------------------------------------


@pytest.mark.e2e
def test_a_control_period_holds_each_control_and_checks_every_simulation_state(di_task):
    """T = 5 controls held for 2 steps against the per-step rollout (T = 10) of the repeated
    controls: the states at the control steps agree, the cost is the task's over those states,
    and feasibility is the per-step rollout's, so a state bound left only between two control
    steps makes a sample infeasible (sample 0: x = 5.25 > 5 after one simulation step, inside at
    the control steps)."""
    held = load_task("double_integrator", horizon=5, control_period=2)
    controls = (
        np.random.default_rng(4).uniform(-1.1, 1.1, (32, 5, 1))
        * np.linspace(1, 0.1, 32)[:, None, None]
    )
    controls[0] = [[-0.9], [0.0], [0.0], [0.0], [0.0]]
    held_rollout, per_step_rollout = make_rollout(held), make_rollout(di_task)
    for start in ((np.array([2.5]), np.array([0.0])), (np.array([4.8]), np.array([0.9]))):
        a = held_rollout(controls, *start)
        b = per_step_rollout(np.repeat(controls, 2, axis=1), *start)
        np.testing.assert_allclose(np.asarray(a.qpos), np.asarray(b.qpos)[:, ::2], atol=1e-5)
        np.testing.assert_array_equal(np.asarray(a.violation), np.asarray(b.violation))
        x, v = np.asarray(a.qpos)[..., 0], np.asarray(a.qvel)[..., 0]
        np.testing.assert_allclose(
            np.asarray(a.cost),
            np.sum(x[:, 1:] ** 2 + v[:, 1:] ** 2 + controls[..., 0] ** 2, axis=1),
            rtol=1e-5,
        )
    assert 0 < int(np.sum(held_rollout(controls, np.array([2.5]), np.array([0.0])).feasible)) < 32
    assert (
        np.all(np.abs(x[0, 1:]) <= 5) and np.all(np.abs(v[0, 1:]) <= 1) and not bool(a.feasible[0])
    )
    # The MJX plant's step holds the control as long; the C MuJoCo plant does too (run_mpc).
    model = held.mjx_model
    data = make_data(held.mj_model, model, "jax").replace(
        qpos=jnp.asarray(start[0], jnp.float32), qvel=jnp.asarray(start[1], jnp.float32)
    )
    # watch (the MJX plant's divergence test) sees every simulation step; the first nonzero code is
    # kept.
    dt = float(held.mj_model.opt.timestep)
    watches = {
        5: lambda d: jnp.where(d.time < 1.5 * dt, 5, 0),
        6: lambda d: jnp.where(d.time > 1.5 * dt, 6, 0),
        0: lambda d: jnp.asarray(0),
    }
    for expected, watch in watches.items():
        stepped, _, code = jax.jit(lambda d, u: mjx_control_step(held, model, d, u, watch))(
            data, jnp.asarray(controls[5, 0])
        )
        np.testing.assert_allclose(np.asarray(stepped.qpos), np.asarray(a.qpos)[5, 1], atol=1e-5)
        assert int(code) == expected and float(stepped.time) == pytest.approx(2 * dt)
    planner = Planner(
        held, Settings().replace(num_samples=16, iterations=1, sigma=0.1, step_size="mppi")
    )
    episode = run_mpc(planner, MpcConfig(max_steps=2, goal_tolerance=0.0))
    np.testing.assert_allclose(episode.body_pos[1], episode.plan_body_pos[0][1], atol=1e-4)
    assert abs(episode.body_pos[1][0] - held.qpos0[0]) > 0.0  # it moved


# ---- horizon in seconds, the task file and errors
# ------------------------------------------------------------


def test_task_file_controls_section(tmp_path):
    """``[controls]``: period and horizon_seconds set the task, spline and knots the planner."""
    from mjx_mppi.tasks import models_dir

    text = (models_dir() / "double_integrator.toml").read_text().replace("horizon = 10\n", "")
    (tmp_path / "double_integrator.xml").write_text(
        (models_dir() / "double_integrator.xml").read_text()
    )
    path = tmp_path / "task.toml"
    path.write_text(
        text + '\n[controls]\nperiod = 2\nhorizon_seconds = 12.0\nspline = "linear"\nknots = 3\n'
    )
    task = load_task(path)
    assert (task.horizon, task.control_period) == (6, 2)  # 12 s / (2 x 1 s)
    sampling = load_settings(task.source).sampling
    assert (sampling.knots, sampling.spline) == (3, "linear")
    assert load_task(path, horizon=4).horizon == 4  # a horizon in steps replaces the seconds
    with pytest.raises(HyperparameterError, match=r"knots \(7\) cannot exceed the horizon T = 6"):
        Planner(task, load_settings(task.source, knots=7))
    with pytest.raises(HyperparameterError, match="sigma has shape"):
        Planner(
            task, load_settings(task.source, sigma=np.full((6, 1), 0.1))
        )  # (T, nu) is not (K, nu)
