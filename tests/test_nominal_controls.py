"""Nominal controls: ``[start] ctrl``, ``MpcConfig(initial_mean=...)`` and ``--initial-ctrl`` set
the first mean (warm starts follow), checked for shape and, under ``reject``, the control box."""

import json

import mujoco
import numpy as np
import pytest

from mjx_mppi import (
    HyperparameterError,
    MpcConfig,
    Planner,
    TaskError,
    load_settings,
    load_task,
    make_task,
    run_mpc,
)
from mjx_mppi.cli._main import main


def _with_start_ctrl(point_mass_file, tmp_path, ctrl: str):
    text = point_mass_file.read_text().replace("[start]\n", f"[start]\nctrl = {ctrl}\n")
    (tmp_path / "point_mass.xml").write_text(
        (point_mass_file.parent / "point_mass.xml").read_text()
    )
    path = tmp_path / "task.toml"
    path.write_text(text)
    return path


def test_start_ctrl_is_held_over_the_horizon_or_given_per_step(point_mass_file, tmp_path):
    held = load_task(_with_start_ctrl(point_mass_file, tmp_path, "[0.5, -0.25]"))
    assert held.ctrl0.shape == (20, 2) and np.all(held.ctrl0 == [0.5, -0.25])
    rows = [[0.01 * t, -0.01 * t] for t in range(20)]
    per_step = load_task(_with_start_ctrl(point_mass_file, tmp_path, str(rows)))
    np.testing.assert_array_equal(per_step.ctrl0, rows)
    # Another horizon than the rows given: the message names the field, the shapes and the fix.
    with pytest.raises(
        TaskError,
        match=r"start\.ctrl must be 2 finite numbers .* or a \(5, 2\) array .*got shape \(20, 2\)",
    ):
        load_task(_with_start_ctrl(point_mass_file, tmp_path, str(rows)), horizon=5)
    # Outside the box: an error under reject, allowed under clip.
    with pytest.raises(
        TaskError, match=r"start\.ctrl\[0\]\[1\] = -2 lies outside the control box \[-1, 1\]"
    ):
        load_task(_with_start_ctrl(point_mass_file, tmp_path, "[0.5, -2.0]"))
    clipped = load_task(
        _with_start_ctrl(point_mass_file, tmp_path, "[0.5, -2.0]"), control_bounds="clip"
    )
    assert np.all(clipped.ctrl0 == [0.5, -2.0])


def test_the_default_nominal_is_zero_moved_into_the_box():
    xml = """<mujoco><worldbody><body name="b"><joint name="x" type="slide"/><geom size="0.1"/>
      </body></worldbody>
    <actuator><motor joint="x" ctrlrange="0.5 1"/><motor joint="x" ctrlrange="-1 1"/>
    <motor joint="x"/></actuator></mujoco>"""
    task = make_task(mujoco.MjModel.from_xml_string(xml), horizon=3)
    np.testing.assert_array_equal(task.ctrl0, np.tile([0.5, 0.0, 0.0], (3, 1)))


def test_the_planner_starts_at_the_tasks_nominal_and_holds_a_vector(point_mass_file, tmp_path):
    task = load_task(_with_start_ctrl(point_mass_file, tmp_path, "[0.5, -0.25]"))
    planner = Planner(task, load_settings(task.source, sigma=0.1))
    np.testing.assert_array_equal(
        np.asarray(planner.init().theta), np.tile(np.float32([0.5, -0.25]), (20, 1))
    )
    np.testing.assert_array_equal(
        np.asarray(planner.init([0.1, 0.2]).theta), np.tile(np.float32([0.1, 0.2]), (20, 1))
    )
    with pytest.raises(HyperparameterError, match=r"initial mean must be 2 finite numbers"):
        planner.init([0.1, 0.2, 0.3])


def test_mpc_config_initial_mean_is_validated_and_hashable():
    a = MpcConfig(initial_mean=np.full((3, 2), 0.5))
    assert a == MpcConfig(initial_mean=[[0.5, 0.5]] * 3) and hash(a) == hash(
        MpcConfig(initial_mean=[[0.5, 0.5]] * 3)
    )
    assert a.initial_mean == ((0.5, 0.5),) * 3 and MpcConfig(
        initial_mean=[0.5, 1]
    ).initial_mean == (0.5, 1.0)
    for bad in ([], [np.nan], "fast", np.zeros((2, 2, 2))):
        with pytest.raises(HyperparameterError, match="initial_mean must be"):
            MpcConfig(initial_mean=bad)


def test_run_mpc_starts_from_the_initial_mean_and_checks_it_first(point_mass_file, compile_counter):
    task = load_task(point_mass_file, control_bounds="clip")
    planner = Planner(task, load_settings(task.source, sigma=0.3))
    first = {}

    def on_step(step, result, info):
        first.setdefault(step, np.asarray(result.diagnostics.mean[0]))

    run_mpc(
        planner,
        load_settings(task.source, max_steps=2, initial_mean=[0.3, -0.7]).mpc,
        on_step=on_step,
    )
    np.testing.assert_array_equal(first[0], np.tile(np.float32([0.3, -0.7]), (20, 1)))
    assert not np.allclose(first[1], first[0])  # a warm start of the plan, not the nominal again
    strict = Planner(load_task(point_mass_file), load_settings(task.source, sigma=0.3))
    before = len(compile_counter)
    with pytest.raises(
        HyperparameterError, match=r"MpcConfig\.initial_mean\[0\]\[1\] = -1.5 lies outside"
    ):
        run_mpc(strict, load_settings(task.source, initial_mean=[0.3, -1.5]).mpc)
    assert len(compile_counter) == before


@pytest.mark.e2e
def test_another_initial_mean_on_the_mjx_plant_compiles_nothing(point_mass_file, compile_counter):
    task = load_task(point_mass_file, control_bounds="clip")
    planner = Planner(task, load_settings(task.source, sigma=0.3))
    first = run_mpc(planner, load_settings(task.source, plant="mjx", initial_mean=[1.0, 1.0]).mpc)
    before = len(compile_counter)
    second = run_mpc(
        planner, load_settings(task.source, plant="mjx", initial_mean=[-1.0, -1.0]).mpc
    )
    assert len(compile_counter) == before, "a new first mean compiled the episode again"
    # The first control applied starts from the nominal: pushed up, then down (sigma 0.3, K = 2).
    assert np.all(first.controls[0] > 0.3) and np.all(second.controls[0] < -0.3)


@pytest.mark.e2e
def test_initial_ctrl_on_the_command_line_is_the_first_mean(tmp_path, capsys):
    """With a tiny fixed step the mean barely moves from --initial-ctrl: the plan applied (the
    mean) is the nominal to 1e-5, after both updates were applied (a nominal whose samples all
    leave the state bounds would skip every update and exit 3: -0.02 keeps them inside)."""
    out = tmp_path / "plan.json"
    argv = [
        "plan",
        "double_integrator",
        "--samples",
        "16",
        "--iterations",
        "2",
        "--step-size",
        "fixed",
        "--eta",
        "1e-6",
        "--initial-ctrl",
        "-0.02",
        "--quiet",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    summary = json.loads(out.read_text())
    assert summary["initial_mean"] == [[-0.02]] * 10 and summary["updates_applied"] == 2
    np.testing.assert_allclose(summary["controls"], [[-0.02]] * 10, atol=1e-5)
