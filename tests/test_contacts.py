"""Obstacles in a scene with contact physics: the prepared model keeps every contact except the
robot-obstacle ones, so a ball rests on the floor, a joint limit and an obstacle's contact with
another object act, the robot passes through an obstacle feeling no force (the exact distance
marks it infeasible instead), and MJX steps the scene as C MuJoCo does."""

import itertools

import jax
import mujoco
import numpy as np
import pytest

from mjx_mppi.sim._rollout import COLLISION, make_rollout
from mjx_mppi.tasks import _collision as collision
from mjx_mppi.tasks._task import make_task

# Constraints on (the default). The robot, a box hull on slide joints 0.3 m up, is driven at
# 1 m/s in x and y: y stops at its joint limit (0.15), x carries it through the box post at
# x = 0.5. A ball rests on the floor; a puck slides at 2 m/s into the post's other side.
SCENE = """
<mujoco>
  <option timestep="0.02"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <geom name="post_box" type="box" size="0.1 0.1 0.3" pos="0.5 0 0.3"/>
    <geom name="post_cylinder" type="cylinder" size="0.1 0.3" pos="0.5 0.8 0.3"/>
    <body name="robot" pos="0 0 0.3">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0" range="-0.15 0.15"/>
      <geom name="hull" type="box" size="0.08 0.08 0.08" mass="1"/>
    </body>
    <body name="ball" pos="-1 0 0.1"><freejoint name="ball"/>
    <geom name="ball" type="sphere" size="0.1" mass="0.5"/></body>
    <body name="puck" pos="0.5 -0.6 0.1"><freejoint name="puck"/>
    <geom name="puck" type="sphere" size="0.1" mass="0.5"/></body>
  </worldbody>
  <actuator><velocity name="vx" joint="x" kv="50"/><velocity name="vy" joint="y" kv="50"/>
  </actuator>
</mujoco>
"""
STEPS = 30
CTRL = (1.0, 1.0)
OBSTACLES = ["post_box", "post_cylinder"]
BALL_Z, PUCK_Y = 4, 10  # qpos indices: the ball's height, the puck's y


def start_qvel(m):
    qvel = np.zeros(m.nv)
    qvel[m.jnt_dofadr[m.joint("puck").id] + 1] = 2.0
    return qvel


def c_rollout(m):
    """(STEPS, nq) C MuJoCo states 1..STEPS from the scene's start, the puck moving."""
    data = mujoco.MjData(m)
    data.qvel[:] = start_qvel(m)
    states = []
    for _ in range(STEPS):
        data.ctrl[:] = CTRL
        mujoco.mj_step(m, data)
        states.append(data.qpos.copy())
    return np.array(states)


@pytest.fixture(scope="module")
def scene():
    m = mujoco.MjModel.from_xml_string(SCENE)
    spec = collision.resolve_obstacles(m, "robot", OBSTACLES, [])
    return m, spec, collision.prepare_collision_model(m, spec)


@pytest.fixture(scope="module")
def mjx_rollout(scene):
    """The planner's own rollout (rollout.make_rollout: MJX on ``task.mj_model``) of the driving
    controls from the moving start: one sample, one compiled program."""
    m, _, _ = scene
    task = make_task(m, horizon=STEPS, body="robot", obstacle_geoms=OBSTACLES, qvel0=start_qvel(m))
    result = make_rollout(task)(np.broadcast_to(np.asarray(CTRL), (1, STEPS, 2)))
    return jax.tree.map(lambda x: np.asarray(x)[0], result)


def collides(m, g1, g2):
    """MuJoCo's contype/conaffinity filter for geoms g1, g2."""
    return bool(
        m.geom_contype[g1] & m.geom_conaffinity[g2] or m.geom_contype[g2] & m.geom_conaffinity[g1]
    )


def test_the_prepared_model_filters_out_exactly_the_robot_obstacle_pairs(scene):
    m, spec, prepared = scene
    robot_obstacle = {frozenset(p) for p in collision.pairs(spec)}
    assert len(robot_obstacle) == 2
    for g1, g2 in itertools.combinations(range(m.ngeom), 2):
        expected = collides(m, g1, g2) and frozenset((g1, g2)) not in robot_obstacle
        assert collides(prepared, g1, g2) == expected, (m.geom(g1).name, m.geom(g2).name)
    assert prepared.opt.disableflags == m.opt.disableflags == 0  # constraints and contacts stay on
    again = collision.prepare_collision_model(
        prepared, collision.resolve_obstacles(prepared, "robot", OBSTACLES, [])
    )
    np.testing.assert_array_equal(
        again.geom_contype, prepared.geom_contype
    )  # a task built on task.mj_model
    np.testing.assert_array_equal(again.geom_conaffinity, prepared.geom_conaffinity)
    assert mujoco.MjModel.from_xml_string(SCENE).geom_contype.tolist() == m.geom_contype.tolist()


def test_the_ball_rests_on_the_floor(mjx_rollout):
    """It fell through the floor (z = -1.78 after 30 steps) when obstacles needed constraints
    off."""
    assert np.abs(mjx_rollout.qpos[1:, BALL_Z] - 0.1).max() < 5e-3


def test_the_robot_passes_through_the_obstacle_feeling_no_force_and_is_infeasible(
    scene, mjx_rollout
):
    m, spec, prepared = scene
    qpos = mjx_rollout.qpos[1:]
    removed = mujoco.MjModel.from_xml_string(
        SCENE.replace('<geom name="post_box"', '<geom name="gone" contype="0" conaffinity="0"')
    )
    robot_without_post = c_rollout(removed)[:, :2]
    np.testing.assert_allclose(c_rollout(prepared)[:, :2], robot_without_post, atol=1e-9, rtol=0)
    np.testing.assert_allclose(qpos[:, :2], robot_without_post, atol=1e-5, rtol=0)
    assert qpos[-1, 0] > 0.5  # through the post, whose faces are at x = 0.4 and 0.6
    assert (
        c_rollout(m)[-1, 0] < 0.33
    )  # the force now excluded: in the unprepared model the post stops it at 0.32
    # The exact distance marks the sample infeasible: 2.6 cm deep in y, the shortest way out.
    assert not mjx_rollout.feasible and mjx_rollout.violation & COLLISION
    data = mujoco.MjData(m)
    clearance = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        clearance.append(collision.host_clearance(m, data, spec))
    assert (
        mjx_rollout.obstacle_distance == pytest.approx(min(clearance), abs=1e-5)
        and min(clearance) < -0.02
    )
    # No contact between the robot and an obstacle exists at the deepest state; the floor's do.
    data.qpos[:] = qpos[int(np.argmin(clearance))]
    mujoco.mj_forward(prepared, data)
    touching = {frozenset(c.geom) for c in data.contact[: data.ncon]}
    assert not touching & {frozenset(p) for p in collision.pairs(spec)} and data.ncon >= 2


def test_joint_limits_and_obstacle_contacts_with_other_objects_still_act(mjx_rollout):
    qpos = mjx_rollout.qpos[1:]
    assert (
        np.abs(qpos[STEPS // 2 :, 1] - 0.15).max() < 0.01
    )  # commanded to 0.6 m, held at the limit
    assert (
        qpos[:, PUCK_Y].max() < -0.18
    )  # the post stops the puck (its face is at y = -0.1, radius 0.1)


def test_mjx_steps_the_scene_as_c_mujoco_does(scene, mjx_rollout):
    _, _, prepared = scene
    np.testing.assert_allclose(mjx_rollout.qpos[1:], c_rollout(prepared), atol=1e-5, rtol=0)


def test_a_task_on_the_scene_loads_with_contacts_on_and_its_model_is_the_prepared_one(scene):
    """The rollout, the MJX plant and the C MuJoCo plant all step ``task.mj_model``."""
    m, _, prepared = scene
    task = make_task(m, horizon=5, body="robot", obstacle_geoms=OBSTACLES)
    assert task.mj_model.opt.disableflags == 0
    np.testing.assert_array_equal(task.mj_model.geom_contype, prepared.geom_contype)
    np.testing.assert_array_equal(task.mj_model.geom_conaffinity, prepared.geom_conaffinity)
