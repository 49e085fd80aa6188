"""The soft distance term: ``[[cost.distance]]``, ``w sum_{t=1..T} max(0, m - d_t)^2``
with d_t the smallest signed distance between two geom groups, from the closed-form distances
of the obstacle check; checked against C MuJoCo's ``mj_geomDistance`` along a rollout."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjx_mppi import TaskError, load_task, make_task
from mjx_mppi.mpc._episode import executed_trajectory
from mjx_mppi.sim import make_rollout
from mjx_mppi.tasks import _terms as terms

XML = """<mujoco><option timestep="0.05"/><worldbody>
  <geom name="post" type="capsule" fromto="0.5 0.1 -0.2 0.5 0.1 0.2" size="0.05"/>
  <geom name="wall_a" type="box" pos="-1 0 0" size="0.05 1 0.2"/>
  <geom name="ellipse" type="ellipsoid" pos="0 2 0" size="0.1 0.2 0.3"/>
  <body name="ball">
    <joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
    <geom name="ball" type="sphere" size="0.1" mass="1"/>
  </body></worldbody>
  <actuator><motor joint="x" ctrlrange="-5 5"/><motor joint="y" ctrlrange="-5 5"/></actuator>
</mujoco>"""

TERM = {"name": "clear", "geoms": ["ball"], "others": ["post"], "margin": 0.3, "weight": 7.0}


def _task(distances=None):
    model = mujoco.MjModel.from_xml_string(XML)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT  # pass through: only distance
    return make_task(model, horizon=12, body="ball", qpos_weight=[1.0, 1.0], distances=distances)


def _host_distances(task, qpos):
    model, data = task.mj_model, mujoco.MjData(task.mj_model)
    post = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "post")
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ball")
    out = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out.append(mujoco.mj_geomDistance(model, data, ball, post, 10.0, None))
    return np.array(out)


def test_the_penalty_is_the_formula_on_c_mujocos_distances():
    plain, soft = _task(), _task([TERM])
    controls = np.zeros((2, 12, 2), np.float32)
    controls[:, :3, 0] = 4.0  # towards the post and past it: some states within the margin
    controls[1, :, 1] = 0.5
    a, b = make_rollout(plain)(controls), make_rollout(soft)(controls)
    for i in range(2):
        d = _host_distances(soft, np.asarray(b.qpos[i], np.float64))
        assert (d[1:] < 0.3).any() and (d[1:] > 0.3).any()
        expected = 7.0 * np.sum(np.maximum(0.3 - d[1:], 0.0) ** 2)
        assert expected > 0.1
        np.testing.assert_allclose(float(b.cost[i] - a.cost[i]), expected, rtol=1e-4, atol=1e-5)
        # The executed-path cost (host, C MuJoCo's distances) agrees with the rollout's.
        traj = executed_trajectory(
            soft, np.asarray(b.qpos[i]), np.asarray(b.qvel[i]), controls[i], b.body_pos[i], {}
        )
        host = float(soft.cost(traj, terms.cast_params(soft.params, np.float32)))
        np.testing.assert_allclose(host, float(b.cost[i]), rtol=1e-4)
    assert bool(b.feasible.all())  # soft: never a feasibility test


def test_margin_and_weight_are_run_time_parameters():
    task = _task([TERM])
    assert task.params["distance.clear.margin"] == 0.3
    assert task.params["distance.clear.weight"] == 7.0


def test_the_task_file_reads_cost_distance(tmp_path):
    (tmp_path / "scene.xml").write_text(XML)
    (tmp_path / "scene.toml").write_text(
        """model = "scene.xml"
horizon = 4
body = "ball"
[[cost.distance]]
name = "walls"
geoms = ["ball"]
other_prefixes = ["wall_", "post"]
margin = 0.2
"""
    )
    task = load_task(tmp_path / "scene.toml")
    (term,) = task.terms
    assert term.kind == "distance" and len(term.obstacle_geoms) == 2
    assert task.params["distance.walls.weight"] == 1.0


@pytest.mark.parametrize(
    "entry, match",
    [
        (dict(geoms=["ball"], others=["nowhere"]), r"no geom named 'nowhere'"),
        (dict(geoms=["ball"]), r"needs geoms in others or other_prefixes"),
        (dict(geoms=["ball"], others=["ball", "post"]), r"are in both groups"),
        (dict(geoms=["ball"], others=["ellipse"]), r"no closed-form distance between geom 'ball'"),
        (dict(geoms=["ball"], other_prefixes=["zz"]), r"no geom name starts with 'zz'"),
        (dict(geoms=["ball"], others=["post"], margin=-1), r"margin has negative entries"),
        (dict(geoms=["ball"], others=["post"], radius=1), r"radius"),
    ],
)
def test_a_bad_distance_term_is_refused_with_the_fix(entry, match):
    with pytest.raises(TaskError, match=match):
        _task([{"name": "clear", **entry}])
