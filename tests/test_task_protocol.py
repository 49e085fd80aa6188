"""The task protocol (mjx_mppi.tasks._protocol): a custom task as a class or as functions.

The double integrator (x_{t+1} = x_t + v_t + u_t / 2, v_{t+1} = v_t + u_t from rest at 0):
controls held at +1 reach x = 0.5, 2, 4.5 after 1, 2, 3 steps, so a constraint ``x <= 1`` is
broken by that sequence and kept by the zero sequence. Known answers, on the rollout itself.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_mppi import Planner, SamplingConfig, TaskError, make_task
from mjx_mppi.sim import make_rollout
from mjx_mppi.tasks import TaskDefinition, models_dir

MODEL = str(models_dir() / "double_integrator.xml")


class Reach:
    """A task written as a class: distance to x = 2 and a wall at x = 1."""

    model = MODEL
    horizon = 3
    params = {"goal": 2.0, "wall": 1.0}

    def cost(self, traj, params):
        return jnp.sum((traj.qpos[1:, 0] - params["goal"]) ** 2)

    def feasible(self, traj, params):
        return jnp.all(traj.qpos[:, 0] <= params["wall"])


def _rollout(task, controls):
    return make_rollout(task)(jnp.asarray(controls, jnp.float32)[..., None])


def test_a_class_is_a_task_and_its_constraint_gives_zero_weight_feasibility():
    definition = Reach()
    assert isinstance(definition, TaskDefinition)
    task = make_task(definition)
    assert (task.name, task.horizon, task.source) == ("Reach", 3, "Reach")
    out = _rollout(task, [[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.5, -0.5, 0.0]])
    np.testing.assert_allclose(out.qpos[0, :, 0], [0.0, 0.5, 2.0, 4.5], atol=1e-5)
    # cost: (0.5-2)^2 + 0 + (4.5-2)^2 = 2.25 + 6.25 = 8.5; the zero sequence 3 * 4 = 12.
    np.testing.assert_allclose(out.cost[:2], [8.5, 12.0], rtol=1e-5)
    assert out.feasible.tolist() == [False, True, True]
    assert int(out.violation[0]) == 32  # "task constraint" alone (the box is kept)


def test_functions_give_the_same_task_and_keywords_beside_a_class_win():
    definition = Reach()
    by_function = make_task(
        MODEL, horizon=3, cost=definition.cost, feasible=definition.feasible, params=Reach.params
    )
    controls = [[1.0, 1.0, 1.0], [0.2, 0.2, -0.4]]
    a, b = _rollout(make_task(definition), controls), _rollout(by_function, controls)
    np.testing.assert_array_equal(a.cost, b.cost)
    np.testing.assert_array_equal(a.feasible, b.feasible)
    shorter = make_task(definition, horizon=2, params={"goal": 0.5, "wall": 10.0})
    out = _rollout(shorter, [[1.0, 1.0]])
    assert shorter.horizon == 2 and bool(out.feasible[0])
    np.testing.assert_allclose(out.cost[0], 0.0 + 1.5**2, rtol=1e-5)


def test_the_planner_counts_samples_that_break_the_task_constraint():
    task = make_task(Reach())
    planner = Planner(task, sampling=SamplingConfig(num_samples=32, iterations=2, seed=0))
    state, info = planner.update(planner.init())
    counts = np.asarray(info.infeasible_samples)
    assert counts.shape == (6,) and counts[5] > 0  # "task constraint"
    assert np.isfinite(np.asarray(info.mean)).all()


@pytest.mark.parametrize(
    "feasible, message",
    [
        (lambda traj: traj.qpos[:, 0] <= 1.0, "feasible must return a boolean scalar per sample"),
        (lambda traj: jnp.sum(traj.qpos), "feasible must return a boolean scalar per sample"),
        (lambda traj: traj.site_xpos["tip"][0] > 0, "the feasible failed when traced"),
        ("x <= 1", "feasible must be a function of a Trajectory"),
    ],
)
def test_a_bad_constraint_is_one_task_error_before_anything_compiles(feasible, message):
    with pytest.raises(TaskError, match=message):
        make_task(MODEL, horizon=3, feasible=feasible)


def test_a_definition_without_a_horizon_is_refused_by_name():
    class NoHorizon:
        model = MODEL

        def cost(self, traj, params):
            return jnp.sum(traj.qpos**2)

    with pytest.raises(TaskError, match="NoHorizon: a task definition needs a horizon"):
        make_task(NoHorizon())
