"""The stacked QP of the paper's appendix and its CVXPY optimum."""

import numpy as np
import pytest

from mjx_mppi import TaskError, make_task
from mjx_mppi.baselines._baselines import FeasibleSetProjection, lqr_qp, solve_qp
from mjx_mppi.tasks import models_dir


def test_qp_objective_equals_rollout_cost(di_qp, di_rollout):
    controls = np.random.default_rng(1).uniform(
        -1, 1, (16, 10, 1)
    )  # N of tests/test_rollout.py: one compiled rollout
    costs = np.asarray(di_rollout(controls).cost)
    for u, cost in zip(controls, costs):
        assert di_qp.objective(u) == pytest.approx(float(cost), rel=1e-5)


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
    xml = (
        (models_dir() / "double_integrator.xml")
        .read_text()
        .replace('damping="0"', 'damping="0" stiffness="3"')
        .replace('<option timestep="1"', '<option timestep="0.5"')
    )
    (tmp_path / "spring.xml").write_text(xml)
    # A linear spring is still linear: build a pendulum-like nonlinearity instead.
    pendulum = """<mujoco><option timestep="0.05"/><worldbody><body>
      <joint name="h" type="hinge" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0 0 -1" size=".05" mass="1"/>
      </body></worldbody><actuator><motor joint="h" ctrlrange="-1 1" ctrllimited="true"/>
      </actuator></mujoco>"""
    (tmp_path / "pendulum.xml").write_text(pendulum)
    task = make_task(tmp_path / "pendulum.xml", horizon=20, qpos0=[2.0], qpos_weight=1.0)
    with pytest.raises(TaskError, match="linear dynamics"):
        lqr_qp(task)


def test_qp_is_the_closed_form_double_integrator_qp(di_task, di_qp):
    """Every matrix of the QP built from rollouts equals the one built from A and B by hand
    (tests/test_theory.py), to float64 rounding."""
    from test_theory import closed_form_lqr_qp

    exact = closed_form_lqr_qp(di_task)
    for field in ("M", "b", "Q", "c", "lower", "upper", "state_lower", "state_upper"):
        np.testing.assert_allclose(
            getattr(di_qp, field), getattr(exact, field), rtol=1e-12, atol=1e-12, err_msg=field
        )
    assert di_qp.constant == pytest.approx(exact.constant, rel=1e-12)


def test_state_responses_are_the_mjx_rollout_states(di_task, di_rollout):
    from mjx_mppi.baselines._baselines import state_responses

    controls = np.random.default_rng(2).uniform(
        -1.5, 1.5, (16, 10, 1)
    )  # N = 16: the fixture's compiled rollout
    out = di_rollout(controls)
    states = state_responses(di_task, controls)
    assert states.shape == (16, 10, 2) and states.dtype == np.float64
    np.testing.assert_allclose(
        states,
        np.concatenate([np.asarray(out.qpos)[:, 1:], np.asarray(out.qvel)[:, 1:]], axis=2),
        rtol=1e-5,
        atol=1e-5,
    )


def test_state_responses_clip_fill_the_fixed_actuators_and_hold_each_control_period(tmp_path):
    """A slide joint driven by two motors, one fixed at 0.5, the other the decision variable,
    clipped to [-1, 1] by the task (MuJoCo's own clamp is off) and held for 3 simulation steps:
    the states equal a hand-written mj_step loop's after every third step."""
    import mujoco

    from mjx_mppi.baselines._baselines import state_responses

    xml = """<mujoco><option timestep="0.1"><flag clampctrl="disable"/></option><worldbody><body>
      <joint name="x" type="slide" axis="1 0 0" damping="0.3"/>
      <geom type="sphere" size="0.1" mass="1"/></body></worldbody><actuator>
      <motor name="push" joint="x" ctrlrange="-1 1" ctrllimited="true"/>
      <motor name="bias" joint="x" gear="2" ctrlrange="-1 1" ctrllimited="true"/></actuator>
      </mujoco>"""
    (tmp_path / "slide.xml").write_text(xml)
    task = make_task(
        tmp_path / "slide.xml",
        horizon=4,
        control_period=3,
        control_bounds="clip",
        qpos0=[0.2],
        qvel0=[-0.1],
        fixed_controls={"bias": 0.5},
    )
    controls = np.array([[[3.0], [-0.5], [-7.0], [0.25]], [[0.0], [1.0], [0.0], [-1.0]]])
    states = state_responses(task, controls)
    m = task.mj_model
    for sequence, got in zip(controls, states):
        data = mujoco.MjData(m)
        data.qpos[:], data.qvel[:] = [0.2], [-0.1]
        for u, row in zip(sequence, got):
            data.ctrl[:] = [np.clip(u[0], -1.0, 1.0), 0.5]
            mujoco.mj_step(m, data, nstep=3)
            np.testing.assert_array_equal(row, [data.qpos[0], data.qvel[0]])


# A pusher on two slide joints and a ball on two slide joints, contacts on: linear until the
# pusher touches the ball (1 m away), which the QP's unit-size probes never reach.
PUSHER_BALL = """<mujoco><option timestep="0.1" gravity="0 0 0"/>
  <worldbody>
    <body name="pusher"><joint name="px" type="slide" axis="1 0 0"/>
      <joint name="py" type="slide" axis="0 1 0"/><geom name="tip" size=".05" mass="1"/></body>
    <body name="ball" pos="1 0 0"><joint name="bx" type="slide" axis="1 0 0"/>
      <joint name="by" type="slide" axis="0 1 0"/><geom name="ball" size=".1" mass=".5"/></body>
  </worldbody>
  <actuator><motor joint="px" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="py" ctrlrange="-1 1" ctrllimited="true"/></actuator></mujoco>"""


NO_CONTACT = ('gravity="0 0 0"/>', 'gravity="0 0 0"><flag contact="disable"/></option>')


def _scene(tmp_path, xml):
    (tmp_path / "scene.xml").write_text(xml)
    return make_task(tmp_path / "scene.xml", horizon=5, qpos_weight=1.0)


@pytest.mark.parametrize(
    "name, edit, reason",
    [
        ("contacts", lambda x: x, "geoms 'tip' and 'ball' can collide"),
        (
            "a hinge",
            lambda x: x.replace('name="by" type="slide"', 'name="by" type="hinge"'),
            "joint 'by' is a hinge joint",
        ),
        (
            "a joint range",
            lambda x: x.replace(*NO_CONTACT).replace(
                '<joint name="px" type="slide" axis="1 0 0"/>',
                '<joint name="px" type="slide" axis="1 0 0" range="-1 1"/>',
            ),
            "joint 'px' has a range",
        ),
    ],
)
def test_the_qp_reference_needs_dynamics_proven_linear(name, edit, reason, tmp_path):
    """The pusher-and-ball scene passes the numeric probe (the probes never reach the ball) but
    is not linear: lqr_qp refuses it, naming why, and the command prints no QP line."""
    from mjx_mppi.baselines._baselines import nonlinearity
    from mjx_mppi.cli._summary import qp_optimum

    task = _scene(tmp_path, edit(PUSHER_BALL))
    assert reason in nonlinearity(task.mj_model)
    with pytest.raises(TaskError, match="not proven linear"):
        lqr_qp(task)
    assert qp_optimum(task) is None


def test_the_pusher_and_ball_scene_is_linear_without_contacts(tmp_path):
    """With contacts off the same scene is proven linear and gets its QP."""
    from mjx_mppi.baselines._baselines import nonlinearity

    task = _scene(
        tmp_path,
        PUSHER_BALL.replace(*NO_CONTACT),
    )
    assert nonlinearity(task.mj_model) is None
    assert np.isfinite(solve_qp(lqr_qp(task))[1])
