"""Targets read from the scene: ``target = { geom | site | body = "name" }`` on a cost
term, read from the model at load time (a static object) or from a mocap body at run time, in
agreement with C MuJoCo's own positions; the goal test follows the term's target."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjx_mppi import TaskError, load_settings, load_task
from mjx_mppi.mpc._episode import make_goal
from mjx_mppi.tasks import _terms as terms

XML = """<mujoco><option timestep="0.05"/><worldbody>
  <geom name="decoy" type="sphere" size="0.02" pos="-0.4 0.1 0" contype="0" conaffinity="0"/>
  <geom name="target" type="sphere" size="0.02" pos="0.3 0.2 0.01" contype="0" conaffinity="0"/>
  <body name="post" pos="0.1 -0.3 0"><site name="post_top" pos="0 0 0.5"/></body>
  <body name="ball" mocap="true" pos="0.5 0.5 0" quat="0.7071068 0 0 0.7071068">
    <geom name="ball_geom" type="sphere" size="0.05" pos="0.1 0 0" contype="0" conaffinity="0"/>
  </body>
  <body name="mass">
    <joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
    <geom name="mass_geom" type="sphere" size="0.05" mass="1" contype="0" conaffinity="0"/>
    <site name="tip" pos="0.05 0 0"/>
  </body></worldbody>
  <actuator><motor joint="x" ctrlrange="-1 1"/><motor joint="y" ctrlrange="-1 1"/></actuator>
</mujoco>"""


def _file(tmp_path, target: str, goal: str = "") -> str:
    (tmp_path / "scene.xml").write_text(XML)
    (tmp_path / "scene.toml").write_text(
        f"""model = "scene.xml"
horizon = 5
body = "mass"
[[cost.site]]
name = "tip"
target = {target}
{goal}"""
    )
    return tmp_path / "scene.toml"


def _geom_xpos(model, name, mocap_pos=None, mocap_quat=None):
    data = mujoco.MjData(model)
    if mocap_pos is not None:
        data.mocap_pos[0], data.mocap_quat[0] = mocap_pos, mocap_quat
    mujoco.mj_forward(model, data)
    return data.geom_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)].copy()


def _target(task, params=None):
    term = task.terms[0]
    return np.asarray(terms.point_target(term, {}, {**task.params, **(params or {})}))


def test_a_static_geom_site_or_body_is_read_at_load_time(tmp_path):
    task = load_task(_file(tmp_path, '{ geom = "target" }'))
    np.testing.assert_allclose(_target(task), [0.3, 0.2, 0.01], atol=1e-12)
    np.testing.assert_allclose(_target(task), _geom_xpos(task.mj_model, "target"), atol=1e-12)
    assert task.terms[0].source == "param"  # a run-time parameter: params may move it
    site = load_task(_file(tmp_path, '{ site = "post_top" }'))
    np.testing.assert_allclose(_target(site), [0.1, -0.3, 0.5], atol=1e-12)
    body = load_task(_file(tmp_path, '{ body = "post" }'))
    np.testing.assert_allclose(_target(body), [0.1, -0.3, 0.0], atol=1e-12)


def test_a_geom_on_a_mocap_body_moves_and_turns_with_it_as_in_c_mujoco(tmp_path):
    task = load_task(_file(tmp_path, '{ geom = "ball_geom" }'))
    assert task.terms[0].source == "mocap"
    model = task.mj_model
    np.testing.assert_allclose(_target(task), _geom_xpos(model, "ball_geom"), atol=1e-6)
    pos, quat = np.array([-0.2, 0.7, 0.1]), np.array([0.5, 0.5, 0.5, 0.5])
    moved = _target(task, {"mocap_pos": pos[None], "mocap_quat": quat[None]})
    np.testing.assert_allclose(moved, _geom_xpos(model, "ball_geom", pos, quat), atol=1e-6)


def test_a_moving_site_is_followed_and_a_moving_geom_refused(tmp_path):
    task = load_task(_file(tmp_path, '{ site = "tip" }'))
    assert task.terms[0].source == "site" and task.terms[0].source_name == "tip"
    with pytest.raises(TaskError, match=r"geom 'mass_geom' is on body 'mass', which moves"):
        load_task(_file(tmp_path, '{ geom = "mass_geom" }'))
    for bad, match in (
        ('{ geom = "nowhere" }', r"no geom named 'nowhere' in the model; its geoms are \["),
        ('{ geom = "target", site = "tip" }', r"a table naming one object of the scene"),
        ('{ joint = "x" }', r"a table naming one object of the scene"),
    ):
        with pytest.raises(TaskError, match=match):
            load_task(_file(tmp_path, bad))


def test_the_goal_test_uses_the_scene_target(tmp_path):
    path = _file(
        tmp_path, '{ geom = "target" }', '[mpc]\ngoal = { site = "tip", tolerance = 0.01 }'
    )
    task, settings = load_task(path), load_settings(path)
    goal = make_goal(task, settings.mpc)
    data = mujoco.MjData(task.mj_model)
    data.qpos[:] = [0.25, 0.2]  # the tip (0.05 ahead of the mass) on the target's x and y
    mujoco.mj_forward(task.mj_model, data)
    assert float(goal(data, task.params)) == pytest.approx(0.01, abs=1e-9)  # z: 0.01 below
