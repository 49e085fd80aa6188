"""The bundled contact scenes reach their goals in closed loop, checked in C MuJoCo.

Each scene runs its own task file (its [planner] and [mpc] settings, the MPPI mean applied) on
the C MuJoCo plant with seed 0, and the goal is checked again here from the executed final
state with C MuJoCo's kinematics, not by trusting the loop's own goal test: the arm's
fingertip at the target, the cartpole's pole upright, the pusher's ball in the goal region,
and no executed state touching an obstacle.
"""

import math
import sys
import types

import mujoco
import numpy as np
import pytest

from mjx_mppi import load_task
from mjx_mppi.tasks._collision import host_clearance


def _final(task, result):
    data = mujoco.MjData(task.mj_model)
    data.qpos[:] = result.qpos[-1]
    if task.mj_model.nmocap:
        data.mocap_pos[:] = task.params["mocap_pos"]
    mujoco.mj_forward(task.mj_model, data)
    return data


def _arm_at_target(task, data):
    tip = data.site_xpos[mujoco.mj_name2id(task.mj_model, mujoco.mjtObj.mjOBJ_SITE, "fingertip")]
    return np.linalg.norm(tip - task.params["mocap_pos"][0]) <= 0.02


def _pole_upright(task, data):
    return abs(data.qpos[1] - math.pi) <= 0.1


def _ball_in_goal(task, data):
    ball = data.xpos[mujoco.mj_name2id(task.mj_model, mujoco.mjtObj.mjOBJ_BODY, "object")]
    return np.linalg.norm(ball[:2] - np.array([0.35, 0.0])) <= 0.05


_EPISODE = """
import sys
import numpy as np
from mjx_mppi import load_settings, load_task, run_mpc
task, settings = load_task(sys.argv[1]), load_settings(sys.argv[1])
result = run_mpc(settings.planner(task), settings.mpc, seed=0)
np.savez(sys.argv[2], qpos=result.qpos, success=result.success, reason=result.reason,
         collisions=result.collisions)
"""


def _episode_job(name):
    """A job job (tests/conftest.py): seed 0's episode of scene ``name`` in a subprocess,
    so the three full-size episodes overlap with the in-process tests."""

    def job(out, run):
        done = run([sys.executable, "-c", _EPISODE, name, str(out / "episode.npz")], text=True)
        assert done.returncode == 0, done.stderr[-3000:]
        with np.load(out / "episode.npz") as saved:
            return types.SimpleNamespace(
                qpos=saved["qpos"],
                success=bool(saved["success"]),
                reason=str(saved["reason"]),
                collisions=int(saved["collisions"]),
            )

    job.__name__ = f"episode_{name}"
    return job


@pytest.mark.e2e
@pytest.mark.parametrize(
    "name, at_goal",
    [
        pytest.param(name, at_goal, marks=pytest.mark.job.with_args(_episode_job(name)))
        for name, at_goal in [
            ("arm_reach", _arm_at_target),
            ("cartpole_swingup", _pole_upright),
            ("pusher", _ball_in_goal),
        ]
    ],
)
def test_bundled_scene_reaches_its_goal_without_touching_an_obstacle(name, at_goal, job):
    task = load_task(name)
    result, _ = job
    assert result.success, result.reason
    assert at_goal(task, _final(task, result)), "the loop's goal test and C MuJoCo disagree"
    assert result.collisions == 0
    if task.obstacles is not None:  # every executed state, measured again on the host
        data = mujoco.MjData(task.mj_model)
        for qpos in result.qpos[1:]:
            data.qpos[:] = qpos
            mujoco.mj_forward(task.mj_model, data)
            assert host_clearance(task.mj_model, data, task.obstacles) >= task.obstacles.margin
