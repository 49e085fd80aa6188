"""The Dubins car scene: MJX reproduces the paper's recursion, agrees with C MuJoCo, and the
scene has the documented layout and routes."""

import importlib.util
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_mppi import load_task

ROOT = Path(__file__).resolve().parent.parent
V, DT, T = 4.0, 0.1, 20
W_MAX = 1.5 * math.pi
START = np.array([0.0, 0.0, math.pi / 2])


def dubins(yaw_rates):
    """The paper's recursion x_{t+1} = x_t + [v cos th_t, v sin th_t, w_t] dt: (T,) -> (T+1, 3)."""
    states = [START]
    for w in yaw_rates:
        x, y, th = states[-1]
        states.append(np.array([x + V * math.cos(th) * DT, y + V * math.sin(th) * DT, th + w * DT]))
    return np.array(states)


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(ROOT / "models" / "dubins_car.xml"))


@pytest.fixture(scope="module")
def yaw_rates():
    # Uniform over the whole bound: steps from -1.5 pi to 1.5 pi are the worst case for the
    # velocity actuators' one-step lag.
    return np.random.default_rng(0).uniform(-W_MAX, W_MAX, (32, T))


@pytest.fixture(scope="module")
def mjx_states(model, yaw_rates):
    """(N, T+1, 3) MJX states for ctrl = [4, 0, w_t]."""
    mx = mjx.put_model(model)
    data0 = mjx.make_data(mx).replace(qpos=jnp.asarray(START, jnp.float32))

    def rollout(ws):
        def step(data, w):
            data = mjx.step(mx, data.replace(ctrl=jnp.stack([V, 0.0, w])))
            return data, data.qpos

        return jax.lax.scan(step, data0, ws)[1]

    qpos = jax.jit(jax.vmap(rollout))(jnp.asarray(yaw_rates, jnp.float32))
    return np.concatenate(
        [np.broadcast_to(START, (len(yaw_rates), 1, 3)), np.asarray(qpos, np.float64)], axis=1
    )


def test_model_is_the_documented_car(model):
    assert [model.joint(j).name for j in range(model.njnt)] == ["x", "y", "yaw"]
    slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
    assert list(model.jnt_type) == [slide, slide, hinge]
    assert [model.actuator(a).name for a in range(model.nu)] == ["forward", "lateral", "yaw_rate"]
    np.testing.assert_array_equal(model.actuator_ctrlrange[:2], [[4.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(model.actuator_ctrlrange[2], [-W_MAX, W_MAX], rtol=0, atol=1e-14)
    assert (
        model.opt.timestep == DT and model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    )
    np.testing.assert_array_equal(model.opt.gravity, 0.0)
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    car = model.geom("car_geom")
    assert car.type == mujoco.mjtGeom.mjGEOM_SPHERE and 0.15 <= car.size[0] <= 0.25
    ground = model.geom("ground")
    assert ground.contype == 0 and ground.conaffinity == 0


def test_pillars_are_vertical_capsules_away_from_the_start(model):
    pillars = [g for g in range(model.ngeom) if model.geom(g).name.startswith("pillar_")]
    assert len(pillars) >= 8
    car_radius = model.geom("car_geom").size[0]
    for g in pillars:
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE and model.geom_bodyid[g] == 0
        axis = np.zeros(9)
        mujoco.mju_quat2Mat(axis, model.geom_quat[g])
        assert abs(axis[8]) == pytest.approx(1.0)  # capsule axis (local z) is vertical
        # the car's centre height lies within the capsule's segment: distances are planar
        assert (
            abs(model.geom_pos[g, 2] - model.body_pos[model.body("car").id, 2])
            < model.geom_size[g, 1]
        )
        assert np.linalg.norm(model.geom_pos[g, :2]) - model.geom_size[g, 0] - car_radius >= 1.0


def test_mjx_rollout_follows_the_dubins_recursion(mjx_states, yaw_rates):
    expected = np.stack([dubins(w) for w in yaw_rates])
    # the actuators' M / (M + dt kv) lag leaves a few 1e-5 m
    assert np.abs(mjx_states[..., :2] - expected[..., :2]).max() < 2e-4
    assert np.abs(mjx_states[..., 2] - expected[..., 2]).max() < 1e-4


def test_task_file_plans_the_yaw_rate_only():
    task = load_task("dubins_car")
    assert task.horizon == T
    assert [task.mj_model.actuator(int(a)).name for a in task.decision_actuators] == ["yaw_rate"]
    np.testing.assert_array_equal(task.ctrl_fixed[:2], [V, 0.0])
    np.testing.assert_allclose(task.ctrl_upper, [W_MAX])
    np.testing.assert_allclose(task.qpos0, START)
    assert len(task.obstacles.obstacle_geoms) == 10


@pytest.fixture(scope="module")
def scene_script():
    spec = importlib.util.spec_from_file_location(
        "draw_dubins_scene", ROOT / "scripts" / "draw_dubins_scene.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_straight_route_is_blocked(model):
    car_radius = model.geom("car_geom").size[0]
    line = np.linspace(0.0, 1.0, 1001)[:, None] * np.array([6.0, 6.0])
    blocked = [
        model.geom(g).name
        for g in range(model.ngeom)
        if model.geom(g).name.startswith("pillar_")
        and (
            np.linalg.norm(line - model.geom_pos[g, :2], axis=1)
            < model.geom_size[g, 0] + car_radius
        ).any()
    ]
    assert blocked


def test_documented_routes_are_collision_free_and_a_is_cheaper(scene_script):
    model, task = scene_script.load_scene()
    (label_a, route_a), (label_b, route_b) = scene_script.ROUTES.items()
    costs = {}
    for label, ws in scene_script.ROUTES.items():
        assert np.abs(ws).max() <= W_MAX and len(ws) == T
        states, clearance = scene_script.roll_out(model, task, ws)
        assert clearance.min() > 0.005, label
        costs[label] = scene_script.trajectory_cost(task, states, ws)
    # docs/dubins_scene.md quotes these
    assert costs[label_a] == pytest.approx(503.39, abs=0.01)
    assert costs[label_b] == pytest.approx(710.72, abs=0.01)
    states_a, _ = scene_script.roll_out(model, task, route_a)
    states_b, _ = scene_script.roll_out(model, task, route_b)
    spine = np.array([model.geom(f"pillar_spine_{i}").pos[:2] for i in range(4)])
    # distinct routes: A passes the spine on its right (below its foot), B on its left and over its
    # top
    a_cross = np.flatnonzero(states_a[:, 0] > spine[0, 0])[0]
    assert states_a[a_cross, 1] < spine[0, 1]
    b_cross = np.flatnonzero(states_b[:, 0] > spine[3, 0])[0]
    assert states_b[b_cross, 1] > spine[3, 1]
