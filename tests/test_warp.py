"""The two MJX backends (``mjx_mppi.backend``): MuJoCo Warp gives the rollouts and plans that
MJX's JAX step gives, on both bundled tasks and a scene with contacts (the benchmark's push
scene, scripts/benchmarks/contact_scene.py, with one ball), and its MJX plant runs the episode
the C MuJoCo plant runs; where Warp cannot be used, the error is one line naming the other.

Tolerances (float32 on both sides, measured on the 2-core CPU): states and obstacle distances
within 2e-5 absolute (measured at most 3e-6 over 20 steps), costs within 2e-5 relative
(measured 2e-7), feasibility and the violation bits exactly; plans from the same seed (the
same samples, weights within float32) within 1e-4 absolute in the controls. Sizes are small:
Warp on a CPU costs about 10 ms per step whatever N, and every program compiles once here.
"""

import sys
from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest

pytest.importorskip("warp", reason="warp-lang is not installed: pip install 'mjx-mppi[warp]' (pins warp-lang==1.18.0)")

from mjx_mppi import MpcConfig, Planner, PlannerConfig, load_task, make_task, run_mpc, terms  # noqa: E402
from mjx_mppi.errors import HyperparameterError, TaskError  # noqa: E402
from mjx_mppi.rollout import COLLISION, CONTROL_BOUND, OVERFLOW, make_rollout, make_single_rollout  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from benchmarks.contact_scene import push_scene, push_task  # noqa: E402 - the benchmark's contact scene, one object

PUSH_SCENE = push_scene(1)

BACKENDS = ("jax", "warp")
STATE_ATOL, COST_RTOL, PLAN_ATOL = 2e-5, 2e-5, 1e-4

# name -> (task, control scale of the random batch, plan sigma)
SCENES = {
    "double_integrator": (lambda: load_task("double_integrator"), 0.6, 0.3),
    "dubins_car": (lambda: load_task("dubins_car"), 2.0, 1.0),
    "push": (push_task, 0.4, 0.3),
}


@pytest.fixture(scope="module", params=sorted(SCENES))
def scene(request):
    """(name, task, controls (8, T, nu), {backend: Rollout}, {backend: (mean (T, nu), IterationInfo (K, ...), calls Warp)}):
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
        start = planner.init()
        state, diagnostics = planner.optimize(start)
        # Which implementation the program steps with: Warp's FFI custom call, or none.
        calls_warp = "stablehlo.custom_call @jax_callable" in planner.optimize.lower(start).as_text()
        plans[backend] = (*jax.tree.map(np.asarray, (state.family.mean(state.theta), diagnostics)), calls_warp)
    return request.param, task, controls, rollouts, plans


@pytest.mark.slow
def test_both_backends_roll_out_the_same_states_costs_and_feasibility(scene):
    name, _, _, rollouts, _ = scene
    jax_out, warp_out = rollouts["jax"], rollouts["warp"]
    for field in ("qpos", "qvel", "controls", "body_pos", "obstacle_distance"):
        np.testing.assert_allclose(getattr(warp_out, field), getattr(jax_out, field), atol=STATE_ATOL, rtol=0,
                                   err_msg=f"{name}: {field}")
    np.testing.assert_allclose(warp_out.cost, jax_out.cost, rtol=COST_RTOL, atol=0)
    np.testing.assert_array_equal(warp_out.violation, jax_out.violation)
    np.testing.assert_array_equal(warp_out.feasible, jax_out.feasible)
    # The batch exercises what it compares: feasible and infeasible samples, and in the push
    # scene contacts and the post.
    assert warp_out.feasible.any() and not warp_out.feasible.all()
    if name == "push":
        out = warp_out
        assert (out.violation[:2] & COLLISION).all() and out.obstacle_distance[:2].max() < -0.05
        assert np.abs(out.qpos[:, 1:, 4] - 0.1).max() < 5e-3  # the ball stays on the floor (z = radius)
        assert out.feasible[2] and out.qpos[2, -1, 2] > 0.3  # pushed straight along x, clear of the post
        assert np.abs(out.qpos[3:, -1, 2] - 0.2).max() < np.abs(out.qpos[2, -1, 2] - 0.2)
        assert (out.violation & CONTROL_BOUND).any()


def test_both_backends_plan_the_same_from_the_same_seed(scene):
    name, _, _, _, plans = scene
    (jax_mean, jax_info, jax_calls_warp), (warp_mean, warp_info, warp_calls_warp) = plans["jax"], plans["warp"]
    assert warp_calls_warp and not jax_calls_warp
    np.testing.assert_allclose(warp_mean, jax_mean, atol=PLAN_ATOL, rtol=0, err_msg=name)
    for field in ("mean_cost", "best_sample_cost", "free_energy"):
        np.testing.assert_allclose(getattr(warp_info, field), getattr(jax_info, field), rtol=1e-4, err_msg=field)
    np.testing.assert_array_equal(warp_info.acceptance, jax_info.acceptance)
    np.testing.assert_array_equal(warp_info.mean_feasible, jax_info.mean_feasible)
    assert (jax_info.status == 0).all() and np.abs(jax_mean).max() > 10 * PLAN_ATOL  # it moved from the zero mean


@pytest.mark.slow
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


def test_contacts_that_overflow_warps_pool_make_every_sample_infeasible():
    """32 worlds with 2 contacts each (the ball on the floor, the pusher on the ball) in a pool
    sized for one world (48): Warp drops contacts, and says so; no sample may count as feasible."""
    task = push_task()
    controls = np.zeros((32, task.horizon, task.nu))
    controls[..., 0] = 0.8
    start = (task.qpos0, task.qvel0, terms.cast_params(task.params, np.float32))
    for worlds, overflowed in ((1, True), (32, False)):
        single = make_single_rollout(task, "warp", worlds=worlds)
        out = jax.jit(jax.vmap(single, in_axes=(0, None, None, None)))(controls, *start)
        assert ((out.violation & OVERFLOW) != 0).all() == overflowed and (~out.feasible).all() == overflowed


def test_a_missing_warp_is_one_line_naming_the_jax_backend(monkeypatch):
    from mujoco.mjx import warp as mjx_warp

    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    task = make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE), horizon=2)
    with pytest.raises(HyperparameterError, match=r"warp-lang.*backend='jax'") as error:
        Planner(task, PlannerConfig(num_samples=4, backend="warp"))
    assert "\n" not in str(error.value)


def test_a_model_feature_warp_lacks_is_one_line_naming_the_jax_backend(monkeypatch):
    """MuJoCo Warp's own refusal (``NotImplementedError`` from ``put_model``) becomes a TaskError
    line naming the task and the fix. Warp's answer is stood in for: its supported enums
    contain MJX's JAX step's, and no scene tried that passes model_check made it refuse."""
    from mujoco import mjx

    put_model = mjx.put_model

    def refuse_warp(m, *args, impl=None, **kwargs):
        if impl == "warp":
            raise NotImplementedError("['SOME_FEATURE'] not\nsupported.")
        return put_model(m, *args, impl=impl, **kwargs)

    monkeypatch.setattr(mjx, "put_model", refuse_warp)
    task = make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE), horizon=2, name="scene")
    with pytest.raises(TaskError, match=r"^make_task: MJX backend 'warp' cannot step this model "
                                        r"\(\['SOME_FEATURE'\] not supported\.\); try backend='jax'$"):
        make_rollout(task, "warp")
    make_rollout(task, "jax")  # the JAX backend still takes it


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
