"""Real-time control: plans read by time, warm starts by the time elapsed, iterations that fit a
deadline, and the planner that runs beside a wall-clock plant (``mjx_mppi.mpc._realtime``)."""

import threading
import time

import jax
import mujoco
import numpy as np
import pytest

import conftest
from mjx_mppi import HyperparameterError, MpcConfig, Planner, Settings, load_task, run_mpc
from mjx_mppi.core._deadline import IterationBudget
from mjx_mppi.core._splines import interpolate
from mjx_mppi.mpc._realtime import AsyncPlanner
from mjx_mppi.sim import make_rollout

# conftest's point mass at a 50 Hz control rate.
POINT_MASS_XML = conftest.POINT_MASS_XML.replace('timestep="0.05"', 'timestep="0.02"')

POINT_MASS_TOML = """model = "point_mass.xml"
horizon = 15
body = "mass"
[start]
qpos = [0.5, -0.4]
[cost]
qpos_weight = [10.0, 10.0]
qvel_weight = [1.0, 1.0]
terminal_qpos_weight = [50.0, 50.0]
control_weight = [0.01, 0.01]
[bounds]
controls = "clip"
[planner]
num_samples = 32
iterations = 2
sigma = 0.5
step_size = "mppi"
[mpc]
max_steps = 150
goal_tolerance = 0.1
hold_steps = 10
"""


@pytest.fixture(scope="module")
def point_mass_path(tmp_path_factory):
    """The task file of a 2-D point mass at a 50 Hz control rate."""
    folder = tmp_path_factory.mktemp("realtime_point_mass")
    return conftest.write_point_mass(folder, POINT_MASS_XML, POINT_MASS_TOML)


@pytest.fixture(scope="module")
def point_mass(point_mass_path):
    """(task, settings) of the point mass."""
    from mjx_mppi import load_settings

    return load_task(point_mass_path), load_settings(point_mass_path)


@pytest.fixture(scope="module")
def planner(point_mass):
    task, settings = point_mass
    return Planner(task, settings)


# -- plans read by time -------------------------------------------------------------------


@pytest.mark.parametrize("spline,knots", [("zero", None), ("cubic", 5), ("linear", 4)])
def test_action_reads_the_control_step_the_rollout_held_and_the_spline_when_smooth(
    point_mass, spline, knots
):
    task, settings = point_mass
    planner = Planner(task, settings.replace(spline=spline, knots=knots))
    state = planner.init(seed=1)
    controls, _, _ = planner.replan(state, task.qpos0, task.qvel0, 0.0)
    controls = np.asarray(controls)
    dt = planner.control_period_s
    assert dt == pytest.approx(0.02)
    plan = planner.make_plan(controls, start=10.0)
    for c in range(task.horizon):
        for frac in (0.0, 0.5, 0.999):
            t = (c + frac) * dt
            np.testing.assert_allclose(np.asarray(planner.action(controls, t)), controls[c])
            np.testing.assert_allclose(plan.action(10.0 + t), controls[c], rtol=1e-6)
    # Before the start the first control, past the horizon the last.
    np.testing.assert_allclose(plan.action(9.0), controls[0])
    np.testing.assert_allclose(plan.action(10.0 + 5 * task.horizon * dt), controls[-1])
    np.testing.assert_allclose(np.asarray(planner.action(controls, 99.0)), controls[-1])
    if knots is None:
        return
    # smooth: the knots' spline at the real control step, clipped to the box.
    times = planner.control_map.knot_times
    at = np.linspace(0.0, task.horizon - 1, 37)
    expected = np.clip(
        interpolate(spline, times, controls[times], at), task.ctrl_lower, task.ctrl_upper
    )
    host = np.stack([plan.action(10.0 + a * dt, smooth=True) for a in at])
    device = np.stack([np.asarray(planner.action(controls, a * dt, smooth=True)) for a in at])
    np.testing.assert_allclose(host, expected, atol=1e-6)
    np.testing.assert_allclose(device, expected, atol=1e-5)
    between = at[(at % 1) > 0.2]
    assert not np.allclose(
        [plan.action(10.0 + a * dt, smooth=True) for a in between],
        [plan.action(10.0 + a * dt) for a in between],
    ), "smooth reads must differ from the hold between control steps"


def test_action_and_replan_refuse_bad_arguments_in_one_line(planner, point_mass):
    task, _ = point_mass
    state = planner.init()
    controls = np.zeros((task.horizon, task.nu))
    with pytest.raises(HyperparameterError, match=r"controls must be a plan's controls.*\(15, 2\)"):
        planner.action(np.zeros(3), 0.1)
    with pytest.raises(HyperparameterError, match="t must be a finite number"):
        planner.action(controls, float("nan"))
    with pytest.raises(HyperparameterError, match="shift must be a finite number >= 0"):
        planner.replan(state, task.qpos0, task.qvel0, -0.5)
    with pytest.raises(HyperparameterError, match="max_steps must be"):
        planner.replan(state, task.qpos0, task.qvel0, 0.0, 0)
    with pytest.raises(HyperparameterError, match="Plan controls must be a finite"):
        planner.make_plan(np.full((task.horizon, task.nu), np.nan))


# -- warm start by the time elapsed -------------------------------------------------------


def test_replan_shifts_the_previous_solution_by_the_time_elapsed(planner, point_mass):
    task, _ = point_mass
    q, v = task.qpos0, task.qvel0
    _, solved, _ = planner.replan(planner.init(seed=2), q, v, 0.0)
    mean = np.asarray(solved.theta)
    for shift, rows in ((0.0, np.arange(15)), (3.0, np.minimum(np.arange(15) + 3, 14))):
        moved = np.asarray(planner.warm_start(solved, shift).theta)
        np.testing.assert_array_equal(moved, np.clip(mean[rows], -1, 1))
    # A fractional shift holds the control step it falls in (the rollouts' zero-order hold).
    moved = np.asarray(planner.warm_start(solved, 2.6).theta)
    np.testing.assert_array_equal(moved, mean[np.minimum(np.arange(15) + 2, 14)])
    # One control step per call is step()'s receding horizon, bit for bit.
    a, b = planner.init(seed=4), planner.init(seed=4)
    _, b, _ = planner.replan(b, q, v, 0.0)
    _, a, _ = planner.step(a, q, v)
    for k in range(3):
        qk = q + 0.05 * k
        step_controls, a, _ = planner.step(a, qk, v)
        replan_controls, b, _ = planner.replan(b, qk, v, 1.0)
        np.testing.assert_array_equal(np.asarray(step_controls), np.asarray(replan_controls))


# -- iterations that fit the deadline -----------------------------------------------------


def test_iteration_budget_fits_a_line_to_the_measured_steps():
    budget = IterationBudget(0.1, 50, margin=1.0)
    assert budget.next() == 1
    budget.record(1, 0.012)  # one point: b = t / n, a = 0
    assert budget.model() == (0.0, pytest.approx(0.012))
    assert budget.next() == 8
    for n in (8, 4, 6, 8):
        budget.record(n, 0.01 + 0.002 * n)  # the line a = 10 ms, b = 2 ms
    a, b = budget.model()
    assert a == pytest.approx(0.01, abs=1e-3) and b == pytest.approx(0.002, rel=0.05)
    assert budget.next() in (44, 45)  # (100 - 10) / 2
    budget.record(45, 0.2)  # a step over the deadline: a miss, and the fit starts from it
    assert budget.misses == 1
    assert budget.model() == (0.0, pytest.approx(0.2 / 45))
    assert budget.next() == 22
    assert IterationBudget(0.001, 7).next() == 1
    with pytest.raises(HyperparameterError):
        IterationBudget(0.0, 5)


def _slowed_rollout(task, delay):
    """The task's rollout, each batch held ``delay[0]`` seconds on the host after it ran."""
    batched = make_rollout(task).batched

    def wait(cost):
        time.sleep(delay[0])
        return cost

    def rollout(controls, qpos0, qvel0, params):
        out = batched(controls, qpos0, qvel0, params)
        cost = jax.pure_callback(
            wait, jax.ShapeDtypeStruct(out.cost.shape, out.cost.dtype), out.cost
        )
        return out._replace(cost=cost)

    return rollout


def test_a_deadline_runs_as_many_iterations_as_fit_and_adapts_when_the_step_slows(point_mass):
    task, settings = point_mass
    delay = [0.004]
    planner = Planner(
        task,
        settings.replace(iterations=30, deadline_ms=200.0, num_samples=8),
        rollout=_slowed_rollout(task, delay),
    )

    def on_step(step, result, info):
        if step == 7:
            delay[0] = 0.04  # every iteration is now 10x slower

    config = MpcConfig(max_steps=14, goal_tolerance=0.0)
    episode = run_mpc(planner, config, seed=0, on_step=on_step)
    k = episode.iterations
    assert k[0] == 1  # nothing measured yet
    assert min(k[3:8]) >= 12, k  # ~170 ms / ~5 ms: most of K = 30
    assert max(k[-3:]) <= 5, k  # ~170 ms / ~41 ms
    assert episode.metrics()["iterations_min"] == 1
    # The slowed step itself overran (its count was fitted to the fast ones); the next adapt.
    assert episode.deadline_misses is not None and 1 <= episode.deadline_misses <= 2
    # Without a deadline every step runs K.
    plain = Planner(task, settings.replace(iterations=3, num_samples=8))
    assert set(run_mpc(plain, MpcConfig(max_steps=3, goal_tolerance=0.0)).iterations) == {3}


def test_the_mjx_plant_refuses_a_deadline(point_mass):
    task, settings = point_mass
    planner = Planner(task, settings.replace(deadline_ms=20.0))
    with pytest.raises(HyperparameterError, match="deadline_ms .* MJX plant"):
        run_mpc(planner, MpcConfig(plant="mjx", max_steps=2))
    with pytest.raises(HyperparameterError, match="deadline_ms must be a finite number > 0"):
        Settings().replace(deadline_ms=-1.0)
    with pytest.raises(HyperparameterError, match="realtime runs the C MuJoCo plant"):
        MpcConfig(plant="mjx", realtime=True)


# -- the planner beside the plant ---------------------------------------------------------


def test_the_state_is_predicted_for_the_time_the_plan_takes_effect(planner, point_mass):
    task, _ = point_mass
    controller = AsyncPlanner(planner, seed=0)
    first = controller.start(task.qpos0, task.qvel0, 0.0, clock=lambda: 0.0)
    controller.stop()
    qpos, qvel = np.array([0.3, 0.2]), np.array([-0.5, 0.1])
    predicted = controller._predict(qpos, qvel, 0.01, 7)
    model = task.mj_model
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    for i in range(7):  # C MuJoCo under the first plan, read at each physics step
        data.ctrl[:] = task.host_ctrl(first.plan.action(0.01 + i * model.opt.timestep))
        mujoco.mj_step(model, data)
    np.testing.assert_array_equal(predicted[0], data.qpos)
    np.testing.assert_array_equal(predicted[1], data.qvel)
    assert not np.allclose(predicted[0], qpos)


def test_a_realtime_episode_replans_beside_the_plant_and_reaches_the_goal(planner, point_mass):
    task, settings = point_mass
    episode = run_mpc(planner, settings.mpc.__class__(**{**vars(settings.mpc), "realtime": True}))
    assert episode.success, episode.reason
    stats = episode.realtime
    m = episode.metrics()["realtime_stats"]
    assert m["replans"] >= 5 and m["replan_rate_hz"] > 5
    assert m["compensate_delay"] is True
    replans = stats.replans
    # Each replan planned from a state measured before it began, published after it began,
    # with the previous solution shifted by the time between the two plans' starts.
    for before, after in zip(replans, replans[1:]):
        assert after.state_time <= after.began <= after.published
        assert after.delay > 0
        assert after.shift == pytest.approx((after.start - before.start) / 0.02)
        assert after.start == pytest.approx(after.state_time + after.predicted_steps * 0.02)
    # Compensated: some replans took the state on to the time their plan took effect.
    assert any(r.predicted_steps > 0 for r in replans)
    assert np.all(np.diff(stats.step_wall_times) > 0)
    assert stats.step_wall_times[-1] >= (episode.steps - 1) * 0.02  # paced to the wall clock
    assert np.all(np.abs(episode.controls) <= 1.0)
    assert not any(t.name == "mjx-mppi planner" and t.is_alive() for t in threading.enumerate())


def test_ctrl_c_and_a_planner_error_end_the_realtime_episode_cleanly(
    planner, point_mass, monkeypatch
):
    task, settings = point_mass
    config = MpcConfig(max_steps=60, goal_tolerance=0.0, realtime=True)

    def interrupt(step, result, info):
        assert info["wall_time"] > 0
        if step == 3:
            raise KeyboardInterrupt

    episode = run_mpc(planner, config, on_step=interrupt)
    assert episode.reason == "interrupted after 4 MPC steps" and not episode.success
    assert not any(t.name == "mjx-mppi planner" and t.is_alive() for t in threading.enumerate())

    calls = {"n": 0}
    original = AsyncPlanner._call

    def failing(self, *args):
        calls["n"] += 1
        if calls["n"] > 4:  # the warm-up, the first plan, two replans, then a fault
            raise RuntimeError("the device went away")
        return original(self, *args)

    monkeypatch.setattr(AsyncPlanner, "_call", failing)
    with pytest.raises(RuntimeError, match="the device went away"):
        run_mpc(planner, config)
    assert not any(t.name == "mjx-mppi planner" and t.is_alive() for t in threading.enumerate())


def test_mpc_realtime_on_the_command_line_reports_rates_and_records_wall_clock_time(
    point_mass_path, tmp_path, capsys
):
    import json

    from mjx_mppi.cli import main
    from mjx_mppi.recording import read_summary

    out, rrd = tmp_path / "rt.json", tmp_path / "rt.rrd"
    argv = ["mpc", str(point_mass_path), "--realtime", "--max-steps", "25", "--no-stop-at-goal"]
    argv += ["--hold-steps", "1", "--quiet", "--json", str(out), "--record", str(rrd)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "replanning " in printed and "Hz" in printed and "from a state to the plan" in printed
    summary = json.loads(out.read_text())
    stats = summary["realtime_stats"]
    assert summary["realtime"] is True and summary["config"]["mpc"]["realtime"] is True
    assert summary["steps"] == 25 and stats["replans"] >= 3 and stats["delay_ms_mean"] > 0
    recording = read_summary(rrd)
    assert recording.mpc_steps == tuple(range(25))
    assert len(recording.wall_times) >= 25
    assert recording.wall_times[-1] == pytest.approx(25 * 0.02, abs=0.2)


def test_a_realtime_episode_without_a_first_plan_stops_with_the_reason(
    planner, point_mass, monkeypatch
):
    def no_plan(self, posted, predict):
        self.failure = "the mean's plan violates: collision, and no sample of the step was feasible"
        return None

    monkeypatch.setattr(AsyncPlanner, "_replan", no_plan)
    episode = run_mpc(planner, MpcConfig(max_steps=5, realtime=True))
    assert episode.steps == 0 and not episode.success and episode.no_feasible_plan
    assert episode.reason.startswith("no feasible plan at MPC step 0: the mean's plan violates")


def test_mpc_with_a_deadline_on_the_command_line_reports_the_iterations_per_step(
    point_mass_path, tmp_path, capsys
):
    import json

    from mjx_mppi.cli import main

    out = tmp_path / "deadline.json"
    argv = ["mpc", str(point_mass_path), "--deadline-ms", "80", "--iterations", "6"]
    argv += ["--max-steps", "6", "--no-stop-at-goal", "--hold-steps", "1", "--quiet"]
    assert main([*argv, "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "per step" in printed and "within the 80 ms deadline" in printed
    summary = json.loads(out.read_text())
    assert summary["deadline_ms"] == 80.0 and summary["config"]["planner"]["deadline_ms"] == 80.0
    assert summary["iterations_min"] == 1 and summary["iterations_max"] <= 6
    assert isinstance(summary["deadline_misses"], int)
