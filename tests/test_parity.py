"""MJX against C MuJoCo on every bundled scene: the planner's batched rollout (float32, MJX's
JAX step) and ``mujoco.mj_step`` (float64) on the task's own model from the task's start, under
the same random controls inside the ctrlrange, give the same states at every step.

Positions within 1e-5 (the arm's within 5e-5: three links and joint limits, float32 through
the constraint solver), velocities within ten times that, and every scene moved by the controls
far beyond its tolerance. The contact scenes' rollouts compile for long on a CPU, so they are in
the end-to-end tier."""

import mujoco
import numpy as np
import pytest

from mjx_mppi import load_task
from mjx_mppi.sim import make_rollout

N = 4
SCENES = [
    pytest.param("double_integrator", 1e-5, id="double_integrator"),
    pytest.param("dubins_car", 1e-5, id="dubins_car"),
    pytest.param("arm_reach", 5e-5, id="arm_reach", marks=pytest.mark.e2e),
    pytest.param("cartpole_swingup", 1e-5, id="cartpole_swingup", marks=pytest.mark.e2e),
    pytest.param("pusher", 1e-5, id="pusher", marks=pytest.mark.e2e),
]


def c_mujoco_path(task, controls):
    """(T+1, nq), (T+1, nv): C MuJoCo stepped from the task's start, each decision control held
    for the task's control period."""
    model = task.mj_model
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
    mujoco.mj_forward(model, data)
    qpos, qvel = [data.qpos.copy()], [data.qvel.copy()]
    for step, ctrl in enumerate(task.plant_controls(controls), start=1):
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data)
        if step % task.control_period == 0:
            qpos.append(data.qpos.copy())
            qvel.append(data.qvel.copy())
    return np.array(qpos), np.array(qvel)


@pytest.mark.parametrize("name, atol", SCENES)
def test_the_mjx_rollout_steps_each_bundled_scene_as_c_mujoco_does(name, atol):
    task = load_task(name)
    rng = np.random.default_rng(0)
    controls = rng.uniform(task.ctrl_lower, task.ctrl_upper, (N, task.horizon, task.nu))
    out = make_rollout(task)(controls)
    moved = 0.0
    for j in range(N):
        qpos, qvel = c_mujoco_path(task, controls[j])
        np.testing.assert_allclose(np.asarray(out.qpos[j]), qpos, atol=atol, rtol=0)
        np.testing.assert_allclose(np.asarray(out.qvel[j]), qvel, atol=10 * atol, rtol=0)
        moved = max(moved, float(np.abs(qpos[-1] - qpos[0]).max()))
    assert moved > 100 * atol  # the controls move the scene far beyond the tolerance
