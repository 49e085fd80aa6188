"""A compiled planner step serves every run-time input on every bundled scene: after the first
``planner.step``, another seed, another start state and other values of every run-time parameter
(weights, targets, mocap poses) compile nothing, and they change the plan (so the inputs are
read, not baked in). The contact scenes' steps compile for long on a CPU, so they are in the
end-to-end tier; the closed loop's own check (a second episode compiles nothing) is in
tests/test_mpc.py."""

import jax
import numpy as np
import pytest

from mjx_mppi import load_settings, load_task

SCENES = [
    pytest.param("double_integrator", id="double_integrator"),
    pytest.param("dubins_car", id="dubins_car", marks=pytest.mark.e2e),
    pytest.param("arm_reach", id="arm_reach", marks=pytest.mark.e2e),
    pytest.param("cartpole_swingup", id="cartpole_swingup", marks=pytest.mark.e2e),
    pytest.param("pusher", id="pusher", marks=pytest.mark.e2e),
]


def _moved(task, params):
    """Every parameter changed: weights and targets scaled and shifted, a mocap body moved (its
    orientation kept: a quaternion is not scaled)."""
    return {
        name: (value if name == "mocap_quat" else 1.1 * np.asarray(value) + 0.05)
        for name, value in params.items()
    }


@pytest.mark.parametrize("name", SCENES)
def test_another_seed_start_and_parameters_compile_nothing(name, compile_counter):
    task = load_task(name)
    # the task file's sigma and tau (the scene's own scale), small N and K, the unit step (the
    # Lipschitz rule's Hessian is a program of its own, compiled once at construction)
    settings = load_settings(name, num_samples=16, iterations=2, seed=0, step_size="mppi")
    planner = settings.planner(task)
    state = planner.init()
    controls, _, _ = planner.step(state, task.qpos0, task.qvel0)
    jax.block_until_ready(controls)
    before = len(compile_counter)
    other = planner.with_params(planner.init(seed=7), _moved(task, task.params))
    qpos = np.asarray(task.qpos0, np.float64).copy()
    qpos[0] += 0.01
    moved, _, _ = planner.step(other, qpos, task.qvel0)
    jax.block_until_ready(moved)
    assert len(compile_counter) == before, f"{name}: another input compiled again"
    assert np.all(np.isfinite(np.asarray(moved)))
    assert not np.array_equal(np.asarray(moved), np.asarray(controls))
