"""Batched MJX rollouts of the double integrator: dynamics and feasibility (agreement with C
MuJoCo: tests/test_parity.py)."""

import jax
import numpy as np
import pytest

from mjx_mppi import make_task
from mjx_mppi.sim._rollout import CONTROL_BOUND, NON_FINITE, STATE_BOUND, make_single_rollout
from mjx_mppi.tasks import models_dir

A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([0.5, 1.0])


def recursion(x0, controls):
    xs = [np.asarray(x0, np.float64)]
    for u in controls:
        xs.append(A @ xs[-1] + B * u)
    return np.array(xs)


# Every batch of this file has N rows, so the session's rollout (di_rollout) compiles once.
N = 16


def padded(*rows):
    """(N, 10, 1) controls: ``rows`` (10, 1) first, zeros after."""
    batch = np.zeros((N, 10, 1))
    for j, row in enumerate(rows):
        batch[j] = row
    return batch


@pytest.fixture(scope="module")
def random_controls():
    return np.random.default_rng(0).uniform(-1.0, 1.0, (N, 10, 1))


def test_mjx_rollout_equals_the_papers_linear_recursion(di_rollout, random_controls):
    out = di_rollout(random_controls)
    for j in range(len(random_controls)):
        expected = recursion([2.5, 0.0], random_controls[j, :, 0])
        np.testing.assert_allclose(out.qpos[j, :, 0], expected[:, 0], atol=1e-5, rtol=0)
        np.testing.assert_allclose(out.qvel[j, :, 0], expected[:, 1], atol=1e-5, rtol=0)
    np.testing.assert_array_equal(out.body_pos[..., 0], out.qpos[..., 0])


def test_cost_is_the_papers_lqr_cost(di_rollout, random_controls):
    out = di_rollout(random_controls)
    for j in range(3):
        x = recursion([2.5, 0.0], random_controls[j, :, 0])
        expected = np.sum(x[1:] ** 2) + np.sum(random_controls[j] ** 2)
        assert float(out.cost[j]) == pytest.approx(expected, rel=1e-5)


def test_vmapped_equals_looped(di_task, di_rollout, random_controls):
    batched = di_rollout(random_controls)
    single = jax.jit(make_single_rollout(di_task))
    for j in range(5):
        one = single(
            random_controls[j],
            di_task.qpos0.astype(np.float32),
            di_task.qvel0.astype(np.float32),
            di_task.params,
        )
        for a, b in zip(
            jax.tree.leaves(one), jax.tree.leaves(batched), strict=True
        ):  # None fields have no leaves
            np.testing.assert_allclose(np.asarray(a), np.asarray(b)[j], rtol=1e-6, atol=1e-6)


def test_state_bound_violated_at_one_step_is_infeasible_touching_is_feasible(di_rollout):
    # From rest at 2.5, u_0 = -1, u_1 = +1 gives v_1 = -1 (touching the bound) then v_2 = 0;
    # u_0 = -1.0 followed by -0.1 pushes v to -1.1 at one step only.
    touch = np.zeros((10, 1))
    touch[0], touch[1] = -1.0, 1.0
    violate = np.zeros((10, 1))
    violate[0], violate[1], violate[2] = -1.0, -0.1, 1.0
    out = di_rollout(padded(touch, violate))
    assert out.qvel[0].min() == -1.0 and bool(out.feasible[0])
    assert out.qvel[1].min() < -1.0
    assert not bool(out.feasible[1]) and int(out.violation[1]) == STATE_BOUND


@pytest.mark.e2e
def test_control_outside_ctrlrange_rejected_or_clipped(di_rollout):
    controls = np.zeros((1, 10, 1))
    controls[0, 3] = 1.5
    out = di_rollout(padded(controls[0]))
    assert int(out.violation[0]) & CONTROL_BOUND and not bool(out.feasible[0])
    clip = make_task(
        models_dir() / "double_integrator.xml", horizon=10, qpos0=[2.5], control_bounds="clip"
    )
    from mjx_mppi.sim import make_rollout

    clipped = make_rollout(clip)(controls)
    assert bool(clipped.feasible[0]) and float(clipped.controls[0, 3, 0]) == 1.0


def test_non_finite_state_makes_the_sample_infeasible_not_nan(di_rollout):
    controls = padded()
    controls[1, 4] = np.inf
    out = di_rollout(controls)
    assert bool(out.feasible[0])
    assert not bool(out.feasible[1]) and int(out.violation[1]) & NON_FINITE
    assert np.isinf(float(out.cost[1])) and not np.isnan(np.asarray(out.cost)).any()


def test_rollout_from_another_start_state_does_not_need_a_new_task(di_rollout):
    out = di_rollout(padded(), qpos0=[-1.0], qvel0=[0.5])
    np.testing.assert_allclose(
        out.qpos[0, :, 0], recursion([-1.0, 0.5], np.zeros(10))[:, 0], atol=1e-5
    )
