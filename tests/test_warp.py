"""The two MJX backends (``mjx_mppi.tasks._backend``): MuJoCo Warp gives the rollouts and plans that
MJX's JAX step gives, on both bundled tasks and a scene with contacts (the benchmark's push
scene, scripts/benchmarks/contact_scene.py, with one ball), and its MJX plant runs the episode
the C MuJoCo plant runs; where Warp cannot be used, the error is one line naming the other.

Tolerances (float32 on both sides): states and obstacle distances
within 2e-5 absolute, costs within 2e-5 relative,
feasibility and the violation bits exactly; plans from the same seed (the
same samples, weights within float32) within 1e-4 absolute in the controls. Sizes are small:
Warp on a CPU launches its kernels one by one, and every program compiles once here.
"""

import sys
from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest

pytest.importorskip(
    "warp",
    reason="warp-lang is not installed: pip install 'mjx-mppi[warp]' (pins warp-lang==1.18.0)",
)

from mjx_mppi import (  # noqa: E402
    HyperparameterError,
    MpcConfig,
    Planner,
    Settings,
    TaskError,
    load_task,
    make_task,
    run_mpc,
)
from mjx_mppi.sim._rollout import (
    COLLISION,
    CONTROL_BOUND,
    OVERFLOW,
    make_rollout,
    make_single_rollout,
)  # noqa: E402
from mjx_mppi.tasks import _terms as terms

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
# The benchmark's contact scene, one object.
from benchmarks.contact_scene import push_scene, push_task  # noqa: E402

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
    """(name, task, controls (8, T, nu), {backend: Rollout}, {backend: (mean (T, nu), IterationInfo
    (K, ...), calls Warp)}):
    8 rollouts of random controls, and K = 3 iterations of N = 16 samples from seed 1."""
    make, scale, sigma = SCENES[request.param]
    task = make()
    controls = np.random.default_rng(0).normal(size=(8, task.horizon, task.nu)) * scale
    if (
        request.param == "push"
    ):  # two samples driven diagonally into the post, one straight at the ball
        controls[:2], controls[2] = 1.0, (1.0, 0.0)
    rollouts, plans = {}, {}
    for backend in BACKENDS:
        rollouts[backend] = jax.tree.map(np.asarray, make_rollout(task, backend)(controls))
        planner = Planner(
            task,
            Settings().replace(num_samples=16, iterations=3, sigma=sigma, seed=1, backend=backend),
        )
        # The K-loop (Algorithm 1) without the plan choice's extra rollouts: one program less to
        # compile.
        start = planner.init()
        state, diagnostics = planner.optimize(start)
        # Which implementation the program steps with: Warp's FFI custom call, or none.
        calls_warp = (
            "stablehlo.custom_call @jax_callable" in planner.optimize.lower(start).as_text()
        )
        plans[backend] = (
            *jax.tree.map(np.asarray, (state.family.mean(state.theta), diagnostics)),
            calls_warp,
        )
    return request.param, task, controls, rollouts, plans


@pytest.mark.e2e
def test_both_backends_roll_out_the_same_states_costs_and_feasibility(scene):
    name, _, _, rollouts, _ = scene
    jax_out, warp_out = rollouts["jax"], rollouts["warp"]
    for field in ("qpos", "qvel", "controls", "body_pos", "obstacle_distance"):
        np.testing.assert_allclose(
            getattr(warp_out, field),
            getattr(jax_out, field),
            atol=STATE_ATOL,
            rtol=0,
            err_msg=f"{name}: {field}",
        )
    np.testing.assert_allclose(warp_out.cost, jax_out.cost, rtol=COST_RTOL, atol=0)
    np.testing.assert_array_equal(warp_out.violation, jax_out.violation)
    np.testing.assert_array_equal(warp_out.feasible, jax_out.feasible)
    # The batch exercises what it compares: feasible and infeasible samples, and in the push
    # scene contacts and the post.
    assert warp_out.feasible.any() and not warp_out.feasible.all()
    if name == "push":
        out = warp_out
        assert (out.violation[:2] & COLLISION).all() and out.obstacle_distance[:2].max() < -0.05
        assert (
            np.abs(out.qpos[:, 1:, 4] - 0.1).max() < 5e-3
        )  # the ball stays on the floor (z = radius)
        assert (
            out.feasible[2] and out.qpos[2, -1, 2] > 0.3
        )  # pushed straight along x, clear of the post
        assert np.abs(out.qpos[3:, -1, 2] - 0.2).max() < np.abs(out.qpos[2, -1, 2] - 0.2)
        assert (out.violation & CONTROL_BOUND).any()


@pytest.mark.e2e
def test_both_backends_plan_the_same_from_the_same_seed(scene):
    name, _, _, _, plans = scene
    (jax_mean, jax_info, jax_calls_warp), (warp_mean, warp_info, warp_calls_warp) = (
        plans["jax"],
        plans["warp"],
    )
    assert warp_calls_warp and not jax_calls_warp
    np.testing.assert_allclose(warp_mean, jax_mean, atol=PLAN_ATOL, rtol=0, err_msg=name)
    for field in ("mean_cost", "best_sample_cost", "free_energy"):
        np.testing.assert_allclose(
            getattr(warp_info, field), getattr(jax_info, field), rtol=1e-4, err_msg=field
        )
    np.testing.assert_array_equal(warp_info.acceptance, jax_info.acceptance)
    np.testing.assert_array_equal(warp_info.mean_feasible, jax_info.mean_feasible)
    assert (jax_info.status == 0).all() and np.abs(
        jax_mean
    ).max() > 10 * PLAN_ATOL  # it moved from the zero mean


@pytest.mark.e2e
def test_the_warp_mjx_plant_runs_the_episode_the_c_mujoco_plant_runs():
    """The same Warp planner in closed loop on the MJX (Warp) plant and on C MuJoCo (float64):
    the same executed states and controls."""
    planner = Planner(
        load_task("double_integrator"),
        Settings().replace(num_samples=16, iterations=2, sigma=0.3, seed=2, backend="warp"),
    )
    episodes = {
        plant: run_mpc(planner, MpcConfig(max_steps=4, goal_tolerance=0.0, plant=plant))
        for plant in ("mjx", "mujoco")
    }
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
        assert ((out.violation & OVERFLOW) != 0).all() == overflowed and (
            ~out.feasible
        ).all() == overflowed


def test_a_missing_warp_is_one_line_naming_the_jax_backend(monkeypatch):
    from mujoco.mjx import warp as mjx_warp

    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    task = make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE), horizon=2)
    with pytest.raises(HyperparameterError, match=r"warp-lang.*backend='jax'") as error:
        Planner(task, Settings().replace(num_samples=4, backend="warp"))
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
    refused = (
        r"MJX backend 'warp' cannot step this model \(\['SOME_FEATURE'\] not supported\.\); "
        r"try backend='jax'$"
    )
    with pytest.raises(TaskError, match=r"^make_task: " + refused):
        make_rollout(task, "warp")
    make_rollout(task, "jax")  # the JAX backend still takes it
    with pytest.raises(
        TaskError, match=r"^make_task: " + refused
    ):  # and a task loaded for Warp is refused at load
        make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE), horizon=2, backend="warp")


def test_bad_backend_options_fail_before_anything_compiles():
    with pytest.raises(HyperparameterError, match="backend must be one of"):
        Settings().replace(backend="cuda")
    with pytest.raises(HyperparameterError, match="applies to backend='warp' only"):
        Settings().replace(backend="jax", graph_mode="warp")
    with pytest.raises(
        HyperparameterError, match="shard_samples is not supported with backend='warp'"
    ):
        Settings().replace(backend="warp", shard_samples=True)
    task = make_task(mujoco.MjModel.from_xml_string(PUSH_SCENE), horizon=2)
    with (
        jax.enable_x64(True),
        pytest.raises(HyperparameterError, match="float32 and jax_enable_x64 is on"),
    ):
        make_rollout(task, "warp")


# ---- models only the Warp backend simulates (model_check.WARP_SIMULATES)
# ----------------------------------------------

FLOOR_BOX = """<mujoco><option timestep="0.01" {option}/><worldbody>
      <geom name="floor" type="plane" size="5 5 .1" {floor}/>
  <body name="box" pos="0 0 {z}"><freejoint/>
  <geom type="{shape}" size="{size}" mass="{mass}" {geom}/><site name="s"/></body>
  </worldbody><actuator>
  <motor name="push" site="s" gear="1 0 0 0 0 0" ctrlrange="-5 5"/>{actuator}</actuator></mujoco>"""


def _floor_box(
    option="",
    floor='friction="1"',
    z="0.1",
    shape="box",
    size=".1 .1 .1",
    mass="1",
    geom='friction="1"',
    actuator="",
):
    return FLOOR_BOX.format(
        option=option,
        floor=floor,
        z=z,
        shape=shape,
        size=size,
        mass=mass,
        geom=geom,
        actuator=actuator,
    )


# feature -> (MJCF with it, make_task arguments, MJCF without it, arguments without it, push
# controls):
# each a scene where the feature moves C MuJoCo's state by 1e-3 or more over the horizon.
WARP_FEATURES = {
    "noslip": (
        _floor_box(option='noslip_iterations="10"'),
        {},
        _floor_box(),
        {},
        (4.0, 2.0),
    ),  # stops the creep under a push
    "fluid drag under implicitfast": (  # a light plate in wind
        _floor_box(
            option='integrator="implicitfast" density="1.2" viscosity="0.1" wind="3 0 0"',
            z="1",
            size=".1 .05 .02",
            mass="0.1",
            geom='fluidshape="ellipsoid" contype="0" conaffinity="0"',
        ),
        {},
        _floor_box(
            option='integrator="implicitfast"',
            z="1",
            size=".1 .05 .02",
            mass="0.1",
            geom='contype="0" conaffinity="0"',
        ),
        {},
        (0.5, -0.5),
    ),
    "condim 1 under the elliptic cone": (  # a frictionless ball keeps sliding
        _floor_box(
            option='cone="elliptic"',
            floor='condim="1"',
            shape="sphere",
            size=".1",
            geom='condim="1"',
        ),
        {"qvel0": [2, 0, 0, 0, 0, 0]},
        _floor_box(option='cone="elliptic"', shape="sphere", size=".1"),
        {"qvel0": [2, 0, 0, 0, 0, 0]},
        (0.0, 1.0),
    ),
}
WARP_HINT = "or plan with MJX's Warp backend"


@pytest.mark.parametrize("feature", sorted(WARP_FEATURES))
def test_a_feature_only_warp_simulates_plans_on_warp_as_c_mujoco_steps_it(feature, tmp_path):
    """The Warp backend's rollout of a task loaded for it equals C MuJoCo's (float64,
    ``baselines.state_responses``) to 1e-4 while the feature moves C MuJoCo's state by more than
    1e-3; the JAX backend refuses the model in one line that points at Warp, at load and when a
    task loaded for Warp is rolled out with it."""
    from mjx_mppi.baselines._baselines import state_responses
    from mjx_mppi.tasks import _model_check as model_check

    assert feature in model_check.WARP_SIMULATES
    assert set(model_check.WARP_SIMULATES) == {
        *WARP_FEATURES,
        "distance sensors (geomdist)",
    }
    with_it, arguments, without_it, arguments_without, pushes = WARP_FEATURES[feature]
    (tmp_path / "on.xml").write_text(with_it)
    (tmp_path / "off.xml").write_text(without_it)
    task = make_task(tmp_path / "on.xml", horizon=50, backend="warp", **arguments)
    controls = np.array(pushes, np.float64)[:, None, None] * np.ones((1, task.horizon, 1))
    out = make_rollout(task, "warp")(controls)
    warp_states = np.concatenate([np.asarray(out.qpos)[:, 1:], np.asarray(out.qvel)[:, 1:]], axis=2)
    c_states = state_responses(task, controls)
    effect = np.abs(
        c_states
        - state_responses(
            make_task(tmp_path / "off.xml", horizon=50, backend="warp", **arguments_without),
            controls,
        )
    ).max()
    assert np.abs(warp_states - c_states).max() < 1e-4 < 1e-3 < effect, (
        np.abs(warp_states - c_states).max(),
        effect,
    )
    with pytest.raises(TaskError) as refused:
        make_task(tmp_path / "on.xml", horizon=50, **arguments)
    assert "\n" not in str(refused.value) and "MJX cannot simulate this model" in str(refused.value)
    assert WARP_HINT in str(refused.value) and 'backend="warp"' in str(refused.value)
    with pytest.raises(TaskError, match=WARP_HINT):
        make_rollout(task, "jax")


def test_a_cost_reading_a_distance_sensor_gets_c_mujocos_distances_on_warp(tmp_path):
    """A ball on a slide toward the floor, the cost the sum of its ``<distance>`` sensor to the
    floor over the states 0..T: the Warp rollout's cost equals C MuJoCo's (the sensor read after
    mj_forward of each C state) within 1e-5 relative, over distances that vary by more than 0.05;
    MJX's JAX step has no such sensor, and its refusal points at Warp."""
    import jax.numpy as jnp

    from mjx_mppi.baselines._baselines import state_responses

    xml = """<mujoco><option timestep="0.01"/><worldbody>
      <geom name="floor" type="plane" size="5 5 .1"/>
      <body name="ball" pos="0 0 0.5"><joint type="slide" axis="1 0 1" damping="1"/>
      <geom name="bead" type="sphere" size=".1" mass="1"/>
      </body></worldbody><actuator><motor name="push" joint="slide" ctrlrange="-20 20"/></actuator>
      <sensor><distance name="gap" geom1="bead" geom2="floor" cutoff="2"/></sensor>
      </mujoco>""".replace('joint type="slide"', 'joint name="slide" type="slide"')
    (tmp_path / "ball.xml").write_text(xml)
    arguments = dict(
        horizon=30, cost=lambda traj: jnp.sum(traj.sensordata["gap"]), trace={"sensors": ["gap"]}
    )
    task = make_task(tmp_path / "ball.xml", backend="warp", **arguments)
    controls = np.stack([np.full((30, 1), -15.0), np.full((30, 1), 10.0)])
    costs = np.asarray(make_rollout(task, "warp")(controls).cost)
    m, data = task.mj_model, mujoco.MjData(task.mj_model)
    expected = []
    for states in state_responses(task, controls):
        gaps = []
        for qpos, qvel in [(task.qpos0, task.qvel0)] + [
            (row[: m.nq], row[m.nq :]) for row in states
        ]:
            data.qpos[:], data.qvel[:] = qpos, qvel
            mujoco.mj_forward(m, data)
            gaps.append(data.sensor("gap").data[0])
        assert np.ptp(gaps) > 0.05
        expected.append(sum(gaps))
    np.testing.assert_allclose(costs, expected, rtol=1e-5)
    with pytest.raises(TaskError, match="sensor 'gap' has type geomdist.*" + WARP_HINT):
        make_task(tmp_path / "ball.xml", **arguments)


def test_the_warp_backend_loads_exactly_the_refused_features_it_simulates(tmp_path):
    """Every model of the JAX step's refusal corpus (tests/test_model_check.py): loaded for the
    Warp backend where its feature is one of WARP_SIMULATES, else refused there too in one line;
    the JAX refusal points at Warp exactly then."""
    from test_model_check import DEGENERATE_CASES, MJX_CASES, _task_file

    simulated = {
        "fluid drag with implicitfast",
        "condim 1 under the elliptic cone",
        "noslip",
        "distance sensor",
    }
    cases = MJX_CASES + [case for case in DEGENERATE_CASES if case[0] == "noslip"]
    assert simulated <= {name for name, _, _ in cases}
    for name, xml, _ in cases:
        folder = tmp_path / name.replace(" ", "_")
        folder.mkdir()
        path = _task_file(folder, xml)
        with pytest.raises(TaskError) as refused:
            load_task(path)
        assert (WARP_HINT in str(refused.value)) == (name in simulated), (name, str(refused.value))
        if name in simulated:
            assert load_task(path, backend="warp").mj_model.nu == 1, name
        else:
            with pytest.raises(TaskError) as refused_too:
                load_task(path, backend="warp")
            assert "\n" not in str(refused_too.value) and "cannot" in str(refused_too.value), name


def test_warps_adhesion_actuator_differs_from_c_mujoco_so_it_stays_refused():
    """An adhesion actuator holding a box on the floor: C MuJoCo's box sinks 0.004 into the
    floor in the first step, Warp's 0.001, as if the adhesion were absent (the reason it is not
    in WARP_SIMULATES)."""
    from mujoco import mjx

    model = mujoco.MjModel.from_xml_string(
        _floor_box(actuator='<adhesion name="grip" body="box" ctrlrange="0 1" gain="30"/>')
    )
    data = mujoco.MjData(model)
    data.ctrl[:] = (0.0, 1.0)
    mujoco.mj_step(model, data)
    warp_data = mjx.make_data(model, impl="warp", naconmax=16, njmax=64).replace(
        ctrl=np.array((0.0, 1.0), np.float32)
    )
    warp_data = jax.jit(mjx.step)(mjx.put_model(model, impl="warp"), warp_data)
    sink_c, sink_warp = 0.1 - data.qpos[2], 0.1 - float(warp_data.qpos[2])
    assert sink_c > 3e-3 and sink_warp < 1.5e-3, (sink_c, sink_warp)
    with pytest.raises(TaskError, match="transmission body"):
        make_task(model, horizon=2, backend="warp", fixed_controls={"grip": 1.0})


@pytest.mark.e2e
def test_the_command_line_plans_a_noslip_scene_with_warp_and_refuses_it_in_one_line_without(
    tmp_path,
):
    """In a real process (Warp's native start-up notice goes to file descriptor 2): without
    --backend warp, exit 2 and one stderr line pointing at it; with it, the plan."""
    import json
    import subprocess

    xml, _, _, _, _ = WARP_FEATURES["noslip"]
    (tmp_path / "box.xml").write_text(xml)
    (tmp_path / "task.toml").write_text(
        'model = "box.xml"\nhorizon = 8\nbody = "box"\n[cost]\n'
        "qpos_target = [0.01, 0, 0.1, 1, 0, 0, 0]\nqpos_weight = [100, 0, 0, 0, 0, 0, 0]\n"
    )
    command = [
        sys.executable,
        "-m",
        "mjx_mppi.cli",
        "plan",
        str(tmp_path / "task.toml"),
        "--samples",
        "8",
        "--iterations",
        "2",
        "--sigma",
        "1",
        "--quiet",
        "--json",
        str(tmp_path / "out.json"),
    ]
    refused = subprocess.run(command, capture_output=True, text=True, timeout=300)
    lines = [line for line in refused.stderr.splitlines() if "Failed to import warp" not in line]
    assert refused.returncode == 2 and len(lines) == 1, refused.stderr
    assert (
        lines[0].startswith("mjx-mppi: error: ")
        and 'noslip_iterations="10"' in lines[0]
        and "--backend warp" in lines[0]
    )
    assert not (tmp_path / "out.json").exists()
    planned = subprocess.run(
        command + ["--backend", "warp"], capture_output=True, text=True, timeout=300
    )
    assert planned.returncode == 0, planned.stderr[-2000:]
    # No banner ("Warp 1.18.0 initialized:", "Module ... load on device") where the command's
    # output goes; the summary's own backend line names MJX-Warp.
    banner = [
        line
        for line in planned.stdout.splitlines()
        if line.startswith(("Warp ", "Module ", "   CUDA", "   Devices"))
    ]
    assert not banner, banner
    assert "backend         MJX-Warp (backend = 'warp' was asked for)" in planned.stdout
    summary = json.loads((tmp_path / "out.json").read_text())
    assert (
        summary["mjx_backend"] == "warp"
        and summary["iterations"] == 2
        and np.isfinite(summary["controls"]).all()
    )


def test_the_jax_refusal_names_no_warp_backend_where_float64_rules_warp_out(tmp_path):
    """With jax_enable_x64 on Warp cannot step at all (float32 only), so the refusal of a noslip
    model stays without the pointer; float32 again, it has it."""
    (tmp_path / "box.xml").write_text(WARP_FEATURES["noslip"][0])
    with jax.enable_x64(True), pytest.raises(TaskError) as refused:
        make_task(tmp_path / "box.xml", horizon=2)
    assert 'noslip_iterations="10"' in str(refused.value) and WARP_HINT not in str(refused.value)
    with pytest.raises(TaskError, match=WARP_HINT):
        make_task(tmp_path / "box.xml", horizon=2)
