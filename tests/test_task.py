"""Task files and the Python task API: loading, defaults, and errors raised at load time."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from mjx_mppi import ConfigError, TaskError, bundled_tasks, load_settings, load_task, make_task
from mjx_mppi.tasks import models_dir

MODELS = models_dir()
DI_XML = MODELS / "double_integrator.xml"
DI_TOML = (MODELS / "double_integrator.toml").read_text()


def write_task(tmp_path: Path, text: str, model: str = "double_integrator.xml") -> Path:
    shutil.copy(DI_XML, tmp_path / "double_integrator.xml")
    path = tmp_path / "task.toml"
    path.write_text(text.replace('model = "double_integrator.xml"', f'model = "{model}"'))
    return path


def test_bundled_task_loads_by_name_with_the_papers_lqr_problem(di_task):
    assert "double_integrator" in bundled_tasks()
    t = di_task
    assert (t.horizon, t.nu, t.num_decisions) == (10, 1, 10)
    np.testing.assert_array_equal(t.qpos0, [2.5])
    np.testing.assert_array_equal(t.qvel0, [0.0])
    np.testing.assert_array_equal([t.ctrl_lower, t.ctrl_upper], [[-1.0], [1.0]])
    np.testing.assert_array_equal(
        [t.qpos_lower, t.qpos_upper, t.qvel_lower, t.qvel_upper], [[-5], [5], [-1], [1]]
    )
    assert t.control_bounds == "reject"
    settings = load_settings("double_integrator")
    assert settings.sampling.num_samples == 1000 and settings.algorithm.sigma == 0.01


def test_python_api_builds_the_same_task(di_task):
    t = make_task(
        DI_XML,
        horizon=10,
        qpos0=[2.5],
        qvel0=[0.0],
        qpos_weight=1.0,
        qvel_weight=1.0,
        control_weight=1.0,
        qpos_lower=-5,
        qpos_upper=5,
        qvel_lower=-1,
        qvel_upper=1,
    )
    for field in (
        "qpos0",
        "qvel0",
        "qpos_weight",
        "qvel_weight",
        "control_weight",
        "qpos_lower",
        "qvel_upper",
        "ctrl_lower",
    ):
        np.testing.assert_array_equal(getattr(t, field), getattr(di_task, field), err_msg=field)


def test_fixed_control_actuator_is_held_and_not_a_decision(tmp_path):
    xml = DI_XML.read_text().replace(
        "</actuator>",
        '<motor name="push" joint="x" gear="1" ctrllimited="true" ctrlrange="0 1"/></actuator>',
    )
    (tmp_path / "two.xml").write_text(xml)
    t = make_task(tmp_path / "two.xml", horizon=3, fixed_controls={"push": 0.25})
    assert t.nu == 1
    np.testing.assert_array_equal(t.decision_actuators, [0])
    np.testing.assert_array_equal(t.ctrl_fixed, [0.0, 0.25])
    with pytest.raises(TaskError, match="fixed_controls.pull: no actuator named 'pull'"):
        make_task(tmp_path / "two.xml", horizon=3, fixed_controls={"pull": 0.25})
    with pytest.raises(TaskError, match="outside its ctrlrange"):
        make_task(tmp_path / "two.xml", horizon=3, fixed_controls={"push": 2.0})
    with pytest.raises(TaskError, match="nothing is left to plan"):
        make_task(tmp_path / "two.xml", horizon=3, fixed_controls={"push": 0.5, "u": 0.0})


def test_custom_cost_replaces_the_quadratic_cost(di_task, tmp_path):
    import jax.numpy as jnp

    from mjx_mppi.sim import make_rollout

    t = make_task(DI_XML, horizon=4, qpos0=[1.0], cost=lambda traj: jnp.sum(traj.qpos[1:, 0]))
    out = make_rollout(t)(np.zeros((1, 4, 1)))
    assert float(out.cost[0]) == pytest.approx(4.0)


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda s: "speed = 3\n" + s, "unknown key 'speed'"),
        (lambda s: s + "\nspeed = 3\n", "unknown key 'speed' in [planner]"),
        (
            lambda s: s.replace("temperature = 1.0", "temperature = -1.0"),
            "[planner] temperature must be",
        ),
        (
            lambda s: s.replace("[cost]", "[cost]\nqpos_wieght = [1.0]"),
            "unknown key 'qpos_wieght' in [cost]",
        ),
        (
            lambda s: s.replace("qpos_weight = [1.0]", "qpos_weight = [1.0, 2.0]"),
            "cost.qpos_weight has length 2, expected 1",
        ),
        (
            lambda s: s.replace("control_weight = [1.0]", "control_weight = [1.0, 1.0]"),
            "cost.control_weight has length 2",
        ),
        (
            lambda s: s.replace("qpos_lower = [-5.0]", "qpos_lower = [6.0]"),
            "bounds.qpos_lower[0] = 6.0 is greater than",
        ),
        (lambda s: s.replace("qvel = [0.0]", "qvel = [nan]"), "start.qvel contains"),
        (
            lambda s: s.replace("qpos = [2.5]", "qpos = [7.0]"),
            "start.qpos[0] = 7.0 lies outside the state bounds",
        ),
        (lambda s: s.replace("horizon = 10", "horizon = 0"), "horizon must be a positive integer"),
        (
            lambda s: s.replace("horizon = 10", 'horizon = "ten"'),
            "horizon must be a positive integer",
        ),
        (
            lambda s: s.replace('controls = "reject"', 'controls = "bounce"'),
            "bounds.controls must be one of",
        ),
        (
            lambda s: s.replace("qpos_weight = [1.0]", "qpos_weight = [-1.0]"),
            "cost.qpos_weight has negative",
        ),
        (lambda s: s.replace('body = "mass"', 'body = "wheel"'), "body 'wheel' does not exist"),
        (lambda s: s.replace("horizon = 10\n", ""), "missing required key 'horizon'"),
        (lambda s: s.replace("[start]", "[start"), "not valid TOML"),
        (
            lambda s: s.replace("qpos_weight = [1.0]", 'qpos_weight = "heavy"'),
            "cost.qpos_weight must be a list",
        ),
    ],
)
def test_bad_task_files_raise_a_task_error_naming_the_field(tmp_path, edit, expected):
    path = write_task(tmp_path, edit(DI_TOML))
    with pytest.raises(
        TaskError
    ) as info:  # the task's sections, then the [planner] and [mpc] tables
        load_task(path)
        load_settings(path)
    assert expected in str(info.value)
    assert str(path) in str(info.value)  # the message names the file it is about


def test_missing_task_file_and_unknown_bundled_name(tmp_path):
    with pytest.raises(TaskError, match="does not exist"):
        load_task(tmp_path / "nope.toml")
    with pytest.raises(TaskError, match="bundled tasks are"):
        load_task("no_such_scene")


def test_missing_mjcf_file_is_named(tmp_path):
    path = write_task(tmp_path, DI_TOML, model="missing.xml")
    with pytest.raises(TaskError, match="missing.xml.*does not exist"):
        load_task(path)


def test_mjcf_rejected_by_mujoco_passes_its_message_with_the_file_name(tmp_path):
    (tmp_path / "broken.xml").write_text(
        "<mujoco><worldbody><body><joint type='slidee'/></body></worldbody></mujoco>"
    )
    path = write_task(tmp_path, DI_TOML, model="broken.xml")
    with pytest.raises(TaskError) as info:
        load_task(path)
    message = str(info.value)
    assert "broken.xml" in message and "MuJoCo rejected the MJCF" in message and "slidee" in message


def test_model_without_actuators_is_rejected(tmp_path):
    (tmp_path / "passive.xml").write_text(
        "<mujoco><worldbody><body><joint type='slide'/><geom "
        "size='.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(TaskError, match="no actuators"):
        make_task(tmp_path / "passive.xml", horizon=5)


def test_task_errors_are_caught_as_config_errors_and_value_errors(tmp_path):
    # Real calls, caught the way a caller that knows nothing of TaskError would catch them.
    for call in (lambda: load_task(tmp_path / "nope.toml"), lambda: make_task(DI_XML, horizon=0)):
        for handler in (ValueError, ConfigError):
            try:
                call()
            except handler as error:
                assert type(error) is TaskError and str(error)
            else:
                pytest.fail(f"{call} raised nothing")
