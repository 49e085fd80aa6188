"""The stacked QP of the paper's appendix and its CVXPY optimum."""

import numpy as np
import pytest

from mjx_mppi.baselines import FeasibleSetProjection, lqr_qp, solve_qp
from mjx_mppi.errors import TaskError
from mjx_mppi import make_task, models_dir


def test_qp_objective_equals_rollout_cost(di_qp, di_rollout):
    controls = np.random.default_rng(1).uniform(-1, 1, (16, 10, 1))  # N of tests/test_rollout.py: one compiled rollout
    costs = np.asarray(di_rollout(controls).cost)
    for u, cost in zip(controls, costs):
        assert di_qp.objective(u) == pytest.approx(float(cost), rel=1e-5)


def test_qp_matrices_are_the_double_integrator_ones(di_qp):
    # x_1 = A x_0 + B u_0: the first state rows of M hold B on u_0 only.
    np.testing.assert_allclose(di_qp.M[:2, 0], [0.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(di_qp.M[:2, 1:], 0.0, atol=1e-6)
    np.testing.assert_allclose(di_qp.b[:4], [2.5, 0.0, 2.5, 0.0], atol=1e-6)
    assert np.linalg.eigvalsh(di_qp.Q)[0] > 0


def test_optimum_satisfies_constraints_with_the_control_bound_active_at_u0(di_qp):
    u_star, f_star = solve_qp(di_qp)
    assert di_qp.is_feasible(u_star, tol=1e-6)
    assert u_star[0, 0] == pytest.approx(-1.0, abs=1e-5)
    assert np.all(np.abs(u_star[1:]) < 1.0 - 1e-3)
    assert f_star == pytest.approx(di_qp.objective(u_star))
    # Optimality: no feasible random perturbation does better.
    rng = np.random.default_rng(0)
    for _ in range(200):
        trial = u_star + 1e-2 * rng.standard_normal(u_star.shape)
        if di_qp.is_feasible(trial):
            assert di_qp.objective(trial) >= f_star - 1e-9


def test_projection_lands_on_the_feasible_set(di_qp):
    project = FeasibleSetProjection(di_qp)
    point = np.full((10, 1), -3.0)
    projected = project(point)
    assert di_qp.is_feasible(projected, tol=1e-6)
    feasible = np.zeros((10, 1))
    np.testing.assert_allclose(project(feasible), feasible, atol=1e-7)


def test_qp_refuses_nonlinear_dynamics(tmp_path):
    xml = (models_dir() / "double_integrator.xml").read_text().replace(
        'damping="0"', 'damping="0" stiffness="3"'
    ).replace('<option timestep="1"', '<option timestep="0.5"')
    (tmp_path / "spring.xml").write_text(xml)
    # A linear spring is still linear: build a pendulum-like nonlinearity instead.
    pendulum = """<mujoco><option timestep="0.05"/><worldbody><body>
      <joint name="h" type="hinge" axis="0 1 0"/><geom type="capsule" fromto="0 0 0 0 0 -1" size=".05" mass="1"/>
      </body></worldbody><actuator><motor joint="h" ctrlrange="-1 1" ctrllimited="true"/></actuator></mujoco>"""
    (tmp_path / "pendulum.xml").write_text(pendulum)
    task = make_task(tmp_path / "pendulum.xml", horizon=20, qpos0=[2.0], qpos_weight=1.0)
    with pytest.raises(TaskError, match="linear dynamics"):
        lqr_qp(task)
