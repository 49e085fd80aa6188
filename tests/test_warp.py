"""The two MJX backends (``mjx_mppi.backend``): MuJoCo Warp gives the rollouts, plans and MJX
plant episodes that MJX's JAX step gives, on both bundled tasks and a scene with contacts.

Tolerances (float32 on both sides, measured on the 2-core CPU): states and obstacle distances
within 2e-5 absolute (measured at most 3e-6 over 20 steps), costs within 2e-5 relative
(measured 2e-7), feasibility and the violation bits exactly; plans from the same seed (the
same samples, weights within float32) within 1e-4 absolute in the controls. Sizes are small:
Warp on a CPU costs about 10 ms per step whatever N, and every program compiles once here.
"""

import jax
import mujoco
import numpy as np
import pytest

pytest.importorskip("warp", reason="warp-lang is not installed: pip install 'mjx-mppi[warp]' (pins warp-lang==1.18.0)")

from mjx_mppi import MpcConfig, Planner, PlannerConfig, load_task, make_task, run_mpc  # noqa: E402
from mjx_mppi.errors import HyperparameterError, TaskError  # noqa: E402
from mjx_mppi.rollout import COLLISION, CONTROL_BOUND, make_rollout  # noqa: E402

BACKENDS = ("jax", "warp")
STATE_ATOL, COST_RTOL, PLAN_ATOL = 2e-5, 2e-5, 1e-4

# Constraints and contacts on: a sphere pusher on slide joints (0.05 m above the floor) pushes a
# free ball along the floor towards x = 1; the capsule post is an obstacle (its contact with the
# pusher excluded, the closed-form distance marks a sample through it infeasible), and the ball
# rolls on the floor and meets the post as the MJCF says.
PUSH_SCENE = """
<mujoco>
  <option timestep="0.02"/>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1"/>
    <geom name="post" type="capsule" size="0.05 0.2" pos="0.25 0.25 0.2"/>
    <body name="pusher" pos="0 0 0.15">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom name="pusher" type="sphere" size="0.1" mass="1"/>
    </body>
    <body name="ball" pos="0.2 0 0.1"><freejoint/><geom name="ball" type="sphere" size="0.1" mass="0.2"/></body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="20" ctrlrange="-1 1"/>
    <velocity name="vy" joint="y" kv="20" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


def push_task():
    model = mujoco.MjModel.from_xml_string(PUSH_SCENE)
    return make_task(model, horizon=15, body="pusher", obstacle_geoms=["post"], control_weight=0.01,
                     bodies=[dict(name="ball", target=[1.0, 0.0, 0.1], weight=10.0)], name="push")


# name -> (task, control scale of the random batch, plan sigma)
SCENES = {
    "double_integrator": (lambda: load_task("double_integrator"), 0.6, 0.3),
    "dubins_car": (lambda: load_task("dubins_car"), 2.0, 1.0),
    "push": (push_task, 0.4, 0.3),
}


@pytest.fixture(scope="module", params=sorted(SCENES))
def scene(request):
    """(name, task, controls (8, T, nu), {backend: Rollout}, {backend: (mean (T, nu), IterationInfo (K, ...))}):
    8 rollouts of random controls, and K = 3 iterations of N = 16 samples from seed 1."""
    make, scale, sigma = SCENES[request.param]
    task = make()
    controls = np.random.default_rng(0).normal(size=(8, task.horizon, task.nu)) * scale
    if request.param == "push":  # two samples driven diagonally into the post, one straight at the ball
        controls[:2], controls[2] = 1.0, (1.0, 0.0)
    rollouts, plans = {}, {}
    for backend in BACKENDS:
        rollouts[backend] = jax.tree.map(np.asarray, make_rollout(task, backend)(controls))
        planner = Planner(task, PlannerConfig(num_samples=16, iterations=3, sigma=sigma, seed=1, backend=backend))
        # The K-loop (Algorithm 1) without the plan choice's extra rollouts: one program less to compile.
        state, diagnostics = planner.optimize(planner.init())
        plans[backend] = jax.tree.map(np.asarray, (state.family.mean(state.theta), diagnostics))
    return request.param, task, controls, rollouts, plans


def test_both_backends_roll_out_the_same_states_costs_and_feasibility(scene):
    name, _, _, rollouts, _ = scene
    jax_out, warp_out = rollouts["jax"], rollouts["warp"]
    for field in ("qpos", "qvel", "controls", "body_pos", "obstacle_distance"):
        np.testing.assert_allclose(getattr(warp_out, field), getattr(jax_out, field), atol=STATE_ATOL, rtol=0,
                                   err_msg=f"{name}: {field}")
    np.testing.assert_allclose(warp_out.cost, jax_out.cost, rtol=COST_RTOL, atol=0)
    np.testing.assert_array_equal(warp_out.violation, jax_out.violation)
    np.testing.assert_array_equal(warp_out.feasible, jax_out.feasible)
    # The batch exercises what it compares: feasible samples, and infeasible ones where the task can have them.
    assert warp_out.feasible.any()
    if name != "push":
        assert not warp_out.feasible.all()


def test_the_contact_scene_pushes_the_ball_and_flags_the_post(scene):
    name, _, controls, rollouts, _ = scene
    if name != "push":
        pytest.skip("the contact scene's own checks")
    out = rollouts["warp"]
    assert (out.violation[:2] & COLLISION).all() and out.obstacle_distance[:2].max() < -0.05
    assert np.abs(out.qpos[:, 1:, 4] - 0.1).max() < 5e-3  # the ball stays on the floor (z = radius)
    assert out.feasible[2] and out.qpos[2, -1, 2] > 0.3  # pushed straight along x, clear of the post
    assert np.abs(out.qpos[3:, -1, 2] - 0.2).max() < np.abs(out.qpos[2, -1, 2] - 0.2)
    assert (out.violation & CONTROL_BOUND).any()


def test_both_backends_plan_the_same_from_the_same_seed(scene):
    name, _, _, _, plans = scene
    (jax_mean, jax_info), (warp_mean, warp_info) = plans["jax"], plans["warp"]
    np.testing.assert_allclose(warp_mean, jax_mean, atol=PLAN_ATOL, rtol=0, err_msg=name)
    for field in ("mean_cost", "best_sample_cost", "free_energy"):
        np.testing.assert_allclose(getattr(warp_info, field), getattr(jax_info, field), rtol=1e-4, err_msg=field)
    np.testing.assert_array_equal(warp_info.acceptance, jax_info.acceptance)
    np.testing.assert_array_equal(warp_info.mean_feasible, jax_info.mean_feasible)
    assert (jax_info.status == 0).all() and np.abs(jax_mean).max() > 10 * PLAN_ATOL  # it moved from the zero mean


def test_the_warp_mjx_plant_runs_the_episode_the_c_mujoco_plant_runs():
    """The same Warp planner in closed loop on the MJX (Warp) plant and on C MuJoCo (float64):
    the same executed states and controls. (The JAX plant's episode is another 35 s compile.)"""
    planner = Planner(load_task("double_integrator"),
                      PlannerConfig(num_samples=16, iterations=2, sigma=0.3, seed=2, backend="warp"))
    episodes = {plant: run_mpc(planner, MpcConfig(max_steps=4, goal_tolerance=0.0, plant=plant))
                for plant in ("mjx", "mujoco")}
    mjx_run, c_run = episodes["mjx"], episodes["mujoco"]
    assert mjx_run.steps == c_run.steps == 4
    np.testing.assert_allclose(mjx_run.qpos, c_run.qpos, atol=STATE_ATOL, rtol=0)
    np.testing.assert_allclose(mjx_run.controls, c_run.controls, atol=PLAN_ATOL, rtol=0)
    assert np.abs(np.diff(c_run.qpos[:, 0])).min() > 1e-3  # the plant moved


def test_a_missing_warp_is_one_line_naming_the_jax_backend(monkeypatch):
    from mujoco.mjx import warp as mjx_warp

    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    task = make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE), horizon=2)
    with pytest.raises(HyperparameterError, match=r"warp-lang.*backend='jax'") as error:
        Planner(task, PlannerConfig(num_samples=4, backend="warp"))
    assert "\n" not in str(error.value)


def test_a_model_feature_one_backend_lacks_names_the_other():
    pgs = make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE.replace('timestep="0.02"', 'timestep="0.02" solver="PGS"')),
                    horizon=2)
    with pytest.raises(TaskError, match=r"'warp' cannot step this model \(.*PGS.*\); try backend='jax'"):
        make_rollout(pgs, "warp")
    cylinder_box = PUSH_SCENE.replace('type="capsule" size="0.05 0.2"', 'type="box" size="0.05 0.05 0.2"').replace(
        'name="pusher" type="sphere" size="0.1"', 'name="pusher" type="cylinder" size="0.1 0.05"')
    task = make_task(mujoco.MjModel.from_xml_string(cylinder_box), horizon=2)  # no obstacles: the pair stays
    with pytest.raises(TaskError, match=r"'jax' cannot step this model \(.*\); try backend='warp'"):
        make_rollout(task, "jax")


def test_bad_backend_options_fail_before_anything_compiles():
    with pytest.raises(HyperparameterError, match="backend must be one of"):
        PlannerConfig(backend="cuda")
    with pytest.raises(HyperparameterError, match="applies to backend='warp' only"):
        PlannerConfig(graph_mode="warp")
    with pytest.raises(HyperparameterError, match="shard_samples is not supported with backend='warp'"):
        PlannerConfig(backend="warp", shard_samples=True)
    task = make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE), horizon=2)
    with jax.enable_x64(True), pytest.raises(HyperparameterError, match="float32 and jax_enable_x64 is on"):
        make_rollout(task, "warp")
