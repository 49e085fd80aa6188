"""Named cost terms (sites, bodies, joints), traced sensors and run-time parameters.

The reference for every cost is C MuJoCo: the same controls stepped with ``mj_step`` and the
site/body poses read from ``MjData``, the quaternion difference from ``mju_subQuat``.
"""

import mujoco
import numpy as np
import pytest

from mjx_mppi import (
    MpcConfig,
    Planner,
    Settings,
    TaskError,
    load_settings,
    load_task,
    make_task,
    run_mpc,
)
from mjx_mppi.sim._rollout import make_rollout
from mjx_mppi.tasks._terms import quat_error

ARM = """
<mujoco model="arm2">
  <option timestep="0.01"/>
  <worldbody>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 0 1" damping="0.1"/>
      <geom type="capsule" fromto="0 0 0 0.5 0 0" size="0.03" mass="1"/>
      <body name="lower" pos="0.5 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" damping="0.1"/>
        <geom type="capsule" fromto="0 0 0 0.5 0 0" size="0.03" mass="1"/>
        <site name="fingertip" pos="0.5 0 0"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.3 0.6 0"><site name="target" size="0.02"/></body>
    <body name="ball" pos="2 0 0.5">
      <freejoint name="ball_free"/>
      <geom type="sphere" size="0.1" mass="1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="shoulder" ctrlrange="-5 5"/>
    <motor joint="elbow" ctrlrange="-5 5"/>
  </actuator>
  <sensor><framepos name="tip_pos" objtype="site" objname="fingertip"/></sensor>
</mujoco>
"""
T = 8


@pytest.fixture(scope="module")
def arm_model():
    return mujoco.MjModel.from_xml_string(ARM)


def c_mujoco_cost(
    model, controls, site_weight, terminal_weight, hinge_target, ball_weight, ball_velocity_weight
):
    """The terms' cost of each control sequence (N, T, 2), stepped and measured in C MuJoCo."""
    data = mujoco.MjData(model)
    costs = []
    for u in controls:
        mujoco.mj_resetData(model, data)
        total = 0.0
        for t in range(len(u)):
            data.ctrl[:] = u[t]
            mujoco.mj_step(model, data)
            mujoco.mj_forward(model, data)
            e = data.site_xpos[0] - data.mocap_pos[0]
            rotation = np.zeros(3)
            mujoco.mju_subQuat(rotation, data.qpos[5:9], model.qpos0[5:9])
            free = np.concatenate([data.qpos[2:5] - model.qpos0[2:5], rotation])
            total += np.sum(e**2 * site_weight) + 2.0 * (data.qpos[1] - hinge_target) ** 2
            total += ball_weight * np.sum(free**2) + ball_velocity_weight * np.sum(
                data.qvel[2:8] ** 2
            )
        costs.append(total + terminal_weight * np.sum(e**2))
    return np.array(costs)


def arm_task(model, **kwargs):
    return make_task(
        model,
        horizon=T,
        sites=[dict(name="fingertip", mocap="target", weight=[1.0, 2.0, 3.0], terminal_weight=5.0)],
        joints=[
            dict(name="elbow", target=0.3, weight=2.0),
            dict(name="ball_free", weight=0.5, velocity_weight=0.1),
        ],
        **kwargs,
    )


def test_site_hinge_and_free_joint_terms_equal_c_mujoco(arm_model):
    task = arm_task(arm_model)
    controls = np.random.default_rng(0).normal(0.0, 2.0, (4, T, 2))
    expected = c_mujoco_cost(arm_model, controls, np.array([1.0, 2.0, 3.0]), 5.0, 0.3, 0.5, 0.1)
    np.testing.assert_allclose(np.asarray(make_rollout(task)(controls).cost), expected, rtol=2e-5)
    # The falling ball's free-joint term is a large part of it: the comparison is not vacuous.
    assert expected.min() > 1.0


def test_quaternion_difference_is_mujocos_subquat():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q, r = rng.normal(size=4), rng.normal(size=4)
        q, r = q / np.linalg.norm(q), r / np.linalg.norm(r)
        expected = np.zeros(3)
        mujoco.mju_subQuat(expected, q, r)
        np.testing.assert_allclose(np.asarray(quat_error(q, r)), expected, atol=2e-5)
        np.testing.assert_allclose(
            np.asarray(quat_error(-q, r)), expected, atol=2e-5
        )  # q and -q: one rotation


def test_a_custom_cost_reads_traced_sensors_and_its_own_params(arm_model):
    def cost(traj, params):
        # framepos of the fingertip is the site's position: the same cost two ways.
        return ((traj.sensordata["tip_pos"][1:] - params["goal"]) ** 2).sum()

    by_sensor = make_task(
        arm_model,
        horizon=T,
        cost=cost,
        trace={"sensors": ["tip_pos"]},
        params={"goal": [0.3, 0.6, 0.0]},
    )
    by_site = make_task(
        arm_model, horizon=T, sites=[dict(name="fingertip", target=[0.3, 0.6, 0.0])]
    )
    controls = np.random.default_rng(2).normal(0.0, 2.0, (3, T, 2))
    sensor_rollout, site_cost = (
        make_rollout(by_sensor),
        np.asarray(make_rollout(by_site)(controls).cost),
    )
    np.testing.assert_allclose(np.asarray(sensor_rollout(controls).cost), site_cost, rtol=1e-5)
    moved = np.asarray(sensor_rollout(controls, params={"goal": [0.0, 1.0, 0.0]}).cost)
    assert not np.allclose(moved, site_cost, rtol=1e-3)


@pytest.mark.parametrize(
    "entry, words",
    [
        (dict(sites=[dict(name="nose", target=[0, 0, 0])]), "no site named 'nose'"),
        (dict(sites=[dict(name="fingertip", target=[0, 0, 0], mocap="target")]), "exactly one of"),
        (dict(sites=[dict(name="fingertip")]), "exactly one of"),
        (dict(sites=[dict(name="fingertip", mocap="upper")]), "is not a mocap body"),
        (dict(sites=[dict(name="fingertip", target=[0, 0])]), "shape (2,), expected (3,)"),
        (
            dict(sites=[dict(name="fingertip", target=[0, 0, 0], weight=-1)]),
            "cost weights must be >= 0",
        ),
        (dict(sites=[dict(name="fingertip", target=[0, 0, 0], colour=1)]), "unknown key 'colour'"),
        (dict(bodies=[dict(name="lower", target_site="nowhere")]), "no site named 'nowhere'"),
        (dict(joints=[dict(name="ball_free", weight=[1, 1, 1])]), "expected (6,)"),
        (dict(joints=[dict(name="ball_free", target=[0, 0, 0, 0, 0, 0, 0])]), "quaternion is zero"),
        (dict(joints=[dict(name="elbow"), dict(name="elbow")]), "given twice"),
        (dict(trace={"sensors": ["nothing"]}), "no sensor named 'nothing'"),
        (dict(params={"qpos_target": [1.0]}), "taken by the task's own parameters"),
    ],
)
def test_bad_terms_name_the_entry_and_the_fix(arm_model, entry, words):
    with pytest.raises(TaskError, match=None) as info:
        make_task(arm_model, horizon=T, **entry)
    assert words in str(info.value) and "\n" not in str(info.value)


def test_params_are_checked_by_name_and_shape(arm_model):
    task = arm_task(arm_model)
    with pytest.raises(TaskError, match="unknown task parameter 'site.nose.target'"):
        task.check_params({"site.nose.target": [0, 0, 0]})
    with pytest.raises(TaskError, match=r"shape \(1, 3\), got shape \(3,\)"):
        task.check_params({"mocap_pos": [0.0, 0.0, 0.0]})


def test_task_file_terms_and_a_site_goal(arm_model, tmp_path):
    (tmp_path / "arm.xml").write_text(ARM)
    (tmp_path / "arm.toml").write_text("""
model = "arm.xml"
horizon = 8
[[cost.site]]
name = "fingertip"
mocap = "target"
weight = 10.0
[[cost.joint]]
name = "elbow"
target = 0.3
[mpc]
goal = { site = "fingertip", tolerance = 0.05 }
""")
    task = load_task(tmp_path / "arm.toml")
    assert [t.prefix for t in task.terms] == ["site.fingertip", "joint.elbow"]
    np.testing.assert_array_equal(task.params["site.fingertip.weight"], [10.0, 10.0, 10.0])
    config = load_settings(task.source).mpc
    assert (config.goal_site, config.goal_tolerance) == ("fingertip", 0.05)
    (tmp_path / "bad.toml").write_text(
        'model = "arm.xml"\nhorizon = 8\n[mpc]\ngoal = { joint = "elbow" }\n'
    )
    load_task(tmp_path / "bad.toml")  # the task is fine; its [mpc] table is the settings'
    with pytest.raises(
        TaskError, match=r"bad.toml: \[mpc\] goal must be a table with one of site, body or qpos"
    ):
        load_settings(tmp_path / "bad.toml")


@pytest.fixture(scope="module")
def reach_planner(arm_model):
    task = make_task(
        arm_model,
        horizon=30,
        control_bounds="clip",
        control_weight=0.001,
        sites=[dict(name="fingertip", mocap="target", weight=10.0, terminal_weight=10.0)],
        qvel_weight=[0.01, 0.01, 0, 0, 0, 0, 0, 0],
    )
    return Planner(
        task,
        Settings().replace(
            num_samples=64, iterations=3, sigma=3.0, temperature=1.0, step_size="mppi"
        ),
    )


@pytest.mark.e2e
def test_moving_the_goal_between_mpc_steps_compiles_nothing(reach_planner, compile_counter):
    planner = reach_planner
    state = planner.init(seed=0)
    qpos, qvel = np.asarray(state.qpos0), np.asarray(state.qvel0)
    controls, state, _ = planner.step(state, qpos, qvel)  # compiles the step
    before = len(compile_counter)
    moved = planner.with_params(
        state, {"mocap_pos": [[-0.3, -0.6, 0.0]], "site.fingertip.weight": [20.0, 20.0, 20.0]}
    )
    controls_moved, _, _ = planner.step(moved, qpos, qvel)
    controls_same, _, _ = planner.step(state, qpos, qvel)
    assert len(compile_counter) == before, "a moved target or a new weight recompiled the step"
    # The same key and samples, another goal: each plan is the better one for its own goal.
    plans = np.stack([np.asarray(controls_same), np.asarray(controls_moved)])
    at_goal = np.asarray(planner.rollout(plans).cost)
    at_moved = np.asarray(planner.rollout(plans, params={"mocap_pos": [[-0.3, -0.6, 0.0]]}).cost)
    assert at_goal[0] < at_goal[1] and at_moved[1] < at_moved[0]
    with pytest.raises(TaskError, match="unknown task parameter"):
        planner.with_params(state, {"target": [0, 0, 0]})


def test_plan_and_mpc_share_one_compiled_step(reach_planner, compile_counter):
    planner = reach_planner
    planner.plan(seed=3)
    programs = planner.step._cache_size()
    run_mpc(planner, MpcConfig(max_steps=2, goal_site="fingertip"), seed=3)
    assert planner.step._cache_size() == programs == 1


@pytest.mark.e2e
@pytest.mark.parametrize("plant", ["mujoco", "mjx"])
def test_mpc_reaches_a_moved_mocap_target_by_its_site_goal(reach_planner, plant):
    config = MpcConfig(max_steps=80, goal_site="fingertip", goal_tolerance=0.08, plant=plant)
    target = np.array([0.3, 0.6, 0.0])
    result = run_mpc(reach_planner, config, seed=0)
    assert result.success, result.reason
    data = mujoco.MjData(reach_planner.task.mj_model)
    data.qpos[:] = result.qpos[-1]
    mujoco.mj_forward(reach_planner.task.mj_model, data)
    assert np.linalg.norm(data.site_xpos[0] - target) <= 0.08
    # Moved at run time (no recompilation: the same planner), the arm goes there instead.
    moved = np.array([[0.6, -0.4, 0.0]])
    result = run_mpc(reach_planner, config, seed=0, params={"mocap_pos": moved})
    data.qpos[:] = result.qpos[-1]
    mujoco.mj_forward(reach_planner.task.mj_model, data)
    assert result.success and np.linalg.norm(data.site_xpos[0] - moved[0]) <= 0.08
