"""The controller keeps controlling: ``MpcConfig.on_infeasible`` and goals that must
hold. A task whose feasible set is not convex (the first control away from zero, |u_0| >= 0.3)
makes the mean of feasible samples infeasible at some steps, so the fallback is exercised."""

from __future__ import annotations

import dataclasses
import functools
import json

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_mppi import MPPI, MpcConfig, Planner, SamplingConfig, make_task, run_mpc
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.mpc._episode import held_from

XML = """<mujoco><option timestep="0.05"/><worldbody><body name="mass">
  <joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
  <geom type="sphere" size="0.05" mass="1" contype="0" conaffinity="0"/></body></worldbody>
  <actuator><motor joint="x" ctrlrange="-1 1"/><motor joint="y" ctrlrange="-1 1"/></actuator>
</mujoco>"""


def _away_from_zero(traj, params):
    return jnp.abs(traj.controls[0, 0]) >= 0.3


def _never(traj, params):
    return jnp.asarray(False)


def _task(feasible=None, qpos0=(0.0, 0.0)):
    """At the target by default: the best control is zero, which the constraint forbids, so the
    mean of the feasible samples (on both sides of zero) is often infeasible."""
    return make_task(
        mujoco.MjModel.from_xml_string(XML),
        horizon=10,
        body="mass",
        qpos0=list(qpos0),
        qpos_weight=[1.0, 1.0],
        control_weight=[0.01, 0.01],
        control_bounds="clip",
        feasible=feasible,
    )


@functools.cache
def _planner_of(feasible, qpos0):
    """One planner per task of this file (its compiled step is reused by every episode)."""
    return Planner(
        _task(feasible, qpos0),
        MPPI(sigma=0.5, temperature=1.0),
        SamplingConfig(num_samples=32, iterations=2),
    )


def _planner(feasible=None, qpos0=(0.0, 0.0)):
    return _planner_of(feasible, tuple(qpos0))


def _episode(feasible, **mpc):
    seen = []

    def on_step(step, result, info):
        seen.append((result, info))

    config = MpcConfig(max_steps=8, goal_tolerance=0.0, **mpc)
    return run_mpc(_planner(feasible), config, on_step=on_step), seen


def test_best_feasible_falls_back_only_where_the_mean_is_infeasible():
    episode, seen = _episode(_away_from_zero)
    assert episode.steps == 8 and episode.plan_feasible.all()
    assert episode.metrics()["fallback_steps"] == int(episode.plan_fallback.sum()) > 0
    for step, (result, info) in enumerate(seen):
        assert info["applied"]
        if info["fallback"]:
            # The mean was infeasible; the candidate applied is the step's best feasible one.
            assert not result.final_mean_feasible and result.source == "best_feasible"
            np.testing.assert_array_equal(result.controls, result.best_controls)
        else:
            assert result.final_mean_feasible and result.source == "mean"
            np.testing.assert_array_equal(result.controls, result.final_mean)
        np.testing.assert_array_equal(episode.controls[step], result.controls[0])
        assert abs(episode.controls[step, 0]) >= 0.3
    assert not episode.plan_from_mean[episode.plan_fallback].any()


def test_a_feasible_mean_is_always_the_plan_applied():
    episode, seen = _episode(None)
    assert episode.metrics()["fallback_steps"] == 0 and episode.plan_from_mean.all()
    for step, (result, _) in enumerate(seen):
        np.testing.assert_array_equal(episode.controls[step], result.final_mean[0])


def test_stop_ends_the_episode_and_mean_applies_the_infeasible_plan():
    stopped, seen = _episode(_away_from_zero, on_infeasible="stop")
    assert stopped.no_feasible_plan and not stopped.success
    assert stopped.steps < 8 and len(seen) == stopped.steps + 1 and not seen[-1][1]["applied"]
    assert "no feasible plan at MPC step" in stopped.reason and "task constraint" in stopped.reason
    anyway, _ = _episode(_away_from_zero, on_infeasible="mean")
    assert anyway.steps == 8 and not anyway.no_feasible_plan
    assert anyway.metrics()["infeasible_steps_applied"] == int((~anyway.plan_feasible).sum()) > 0
    assert anyway.metrics()["fallback_steps"] == 0


def test_with_no_feasible_candidate_the_stop_names_the_constraint():
    episode, seen = _episode(_never)
    assert episode.steps == 0 and episode.no_feasible_plan and len(seen) == 1
    result, info = seen[0]
    assert not info["applied"] and len(result.diagnostics.acceptance) == 2
    assert "no sample of the step was feasible (rejected: task constraint 100%)" in episode.reason
    assert "the mean's plan violates: task constraint" in episode.reason


@pytest.mark.e2e
def test_the_mjx_plant_falls_back_and_stops_as_the_c_plant_does():
    for feasible, mode in ((_away_from_zero, "best_feasible"), (_never, "best_feasible")):
        planner = _planner(feasible)
        c = run_mpc(planner, MpcConfig(max_steps=6, goal_tolerance=0.0, on_infeasible=mode))
        m = run_mpc(
            planner, MpcConfig(max_steps=6, goal_tolerance=0.0, on_infeasible=mode, plant="mjx")
        )
        assert (c.steps, c.no_feasible_plan) == (m.steps, m.no_feasible_plan)
        np.testing.assert_array_equal(c.plan_fallback, m.plan_fallback)
        np.testing.assert_allclose(c.controls, m.controls, atol=1e-5)
        assert c.reason.split(";")[0] == m.reason.split(";")[0]
    planner = _planner(qpos0=(0.5, 0.5))
    for stop in (True, False):
        config = MpcConfig(max_steps=50, goal_tolerance=0.3, hold_steps=5, stop_at_goal=stop)
        c = run_mpc(planner, config)
        m = run_mpc(planner, dataclasses.replace(config, plant="mjx"))
        assert (c.steps, c.success, c.held_from) == (m.steps, m.success, m.held_from)
        np.testing.assert_array_equal(c.at_goal, m.at_goal)


def test_held_from_needs_consecutive_steps():
    assert held_from([True, False, True, True], 2) == 2
    assert held_from([True, False, True, False, True], 2) is None
    assert held_from([False, True], 1) == 1 and held_from([], 1) is None


def test_a_goal_must_hold_for_hold_steps():
    planner = _planner(qpos0=(0.5, 0.5))
    touch = run_mpc(planner, MpcConfig(max_steps=60, goal_tolerance=0.3))
    assert touch.success and touch.steps == touch.first_goal_step + 1
    held = run_mpc(planner, MpcConfig(max_steps=60, goal_tolerance=0.3, hold_steps=5))
    assert held.success and held.held_from is not None
    assert held.at_goal[held.held_from : held.held_from + 5].all()
    assert held.steps == held.held_from + 5
    whole = run_mpc(
        planner, MpcConfig(max_steps=80, goal_tolerance=0.3, hold_steps=5, stop_at_goal=False)
    )
    assert whole.steps == 80 and whole.success and "held for 5 steps" in whole.reason
    # The same run: it reaches the goal, holds it, then drifts out (which a first touch hides).
    assert whole.held_from == held.held_from and whole.goal_steps < 80 - whole.first_goal_step
    never = run_mpc(planner, MpcConfig(max_steps=30, goal_tolerance=1e-6, stop_at_goal=False))
    assert never.steps == 30 and not never.success and never.held_from is None


def test_mpc_config_checks_the_new_options():
    for bad, match in (
        (dict(on_infeasible="skip"), "on_infeasible must be one of"),
        (dict(hold_steps=0), "hold_steps must be an integer >= 1"),
        (dict(hold_steps=5, max_steps=3), r"hold_steps \(5\) cannot exceed max_steps \(3\)"),
        (dict(stop_at_goal="yes"), "stop_at_goal must be true or false"),
    ):
        with pytest.raises(HyperparameterError, match=match):
            MpcConfig(**bad)


# Gravity along x beats the largest control (2 against 1 m/s^2), so every path leaves the bound
# x <= 0.5 the mass starts on: no sample and no mean is ever feasible.
FALLING_XML = XML.replace('timestep="0.05"', 'timestep="0.05" gravity="2 0 0"')
FALLING_TOML = """model = "falling.xml"
horizon = 5
body = "mass"
[start]
qpos = [0.5, 0.0]
[cost]
qpos_weight = [1.0, 1.0]
[bounds]
qpos_upper = [0.5, 1.0]
controls = "clip"
[planner]
num_samples = 8
iterations = 2
sigma = 0.3
[mpc]
max_steps = 3
"""


def test_the_cli_stops_with_a_named_constraint_a_non_zero_exit_and_the_step_recorded(tmp_path):
    from mjx_mppi.cli import _main as cli
    from mjx_mppi.recording import read_summary

    (tmp_path / "falling.xml").write_text(FALLING_XML)
    (tmp_path / "falling.toml").write_text(FALLING_TOML)
    out, rrd = tmp_path / "run.json", tmp_path / "run.rrd"
    argv = ["mpc", str(tmp_path / "falling.toml"), "--json", str(out), "--record", str(rrd)]
    assert cli.main(argv + ["--quiet"]) == cli.EXIT_NO_RESULT
    summary = json.loads(out.read_text())
    assert summary["no_feasible_plan"] and summary["steps"] == 0
    assert summary["on_infeasible"] == "best_feasible" and summary["fallback_steps"] == 0
    assert "the mean's plan violates: state bound" in summary["reason"]
    assert "rejected: state bound 100%" in summary["reason"]
    # The failing step's two iterations are in the recording, though nothing was executed.
    assert read_summary(rrd).iterations == (0, 1)
