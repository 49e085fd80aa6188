"""Scenes MJX cannot take: each feature named in one TaskError line at load time, with the fix.

Every case is a small MJCF with one feature that mujoco-mjx 3.17 (JAX implementation) cannot
simulate. Each is checked three ways: MJX itself refuses it (``put_model`` or ``make_data``
raises ``NotImplementedError``: the rule is no stricter than MJX), ``load_task`` raises one
``TaskError`` line naming the element and the fix before anything compiles, and the command
line exits 2 with that line alone on stderr. The diagnostic flags (energy, fwdinv) are
cleared with one warning instead; the bundled scenes pass untouched.
"""

import json
import warnings

import jax
import mujoco
import numpy as np
import pytest

from mjx_mppi import TaskError, load_task, make_task
from mjx_mppi.cli._main import main
from mjx_mppi.tasks import _model_check as model_check
from mjx_mppi.tasks import models_dir

# One slide joint on body "mass" and one actuator, so the double integrator's task file fits.
SCENE = """<mujoco>{option}
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" pos="0 0 -1"/>
    {world}
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0"/>
      <geom name="ball" {geom}/>
      <site name="tip"/>
    </body>
  </worldbody>
  {extra}
  <actuator>{actuator}</actuator>
</mujoco>"""


def scene(
    option="",
    world="",
    geom='type="sphere" size="0.1" mass="1"',
    extra="",
    actuator='<motor name="u" joint="x" ctrlrange="-1 1"/>',
):
    return SCENE.format(option=option, world=world, geom=geom, extra=extra, actuator=actuator)


PID = (
    '<extension><plugin plugin="mujoco.pid"><instance name="pid1"><config key="kp" '
    'value="10"/></instance></plugin></extension>'
)

# (name, MJCF, fragments the one-line message must contain: the element and the fix)
MJX_CASES = [
    ("PGS solver", scene(option='<option solver="PGS"/>'), ['solver="PGS"', 'use solver="Newton"']),
    (
        "implicit integrator",
        scene(option='<option integrator="implicit"/>'),
        ['integrator="implicit"', '"implicitfast"'],
    ),
    (
        "override flag",
        scene(option='<option><flag override="enable"/></option>'),
        ['<flag override="enable"/>', "remove it"],
    ),
    (
        "fluid drag with implicitfast",
        scene(option='<option integrator="implicitfast" density="1.2"/>'),
        ["fluid drag", 'integrator="Euler"'],
    ),
    (
        "adhesion actuator",
        scene(actuator='<adhesion name="grip" body="mass" ctrlrange="0 1"/>'),
        ["actuator 'grip' has transmission body", "joint, tendon or site transmission"],
    ),
    (
        "slider-crank",
        scene(
            actuator='<general name="crank" cranksite="tip" slidersite="tip" cranklength="0.1"/>'
        ),
        ["actuator 'crank' has transmission slidercrank"],
    ),
    (
        "user dynamics",
        scene(actuator='<general name="act" joint="x" dyntype="user"/>'),
        ["actuator 'act' has dyntype user", "no user callbacks"],
    ),
    (
        "user gain",
        scene(actuator='<general name="act" joint="x" gaintype="user"/>'),
        ["actuator 'act' has gaintype user"],
    ),
    (
        "user bias",
        scene(actuator='<general name="act" joint="x" biastype="user"/>'),
        ["actuator 'act' has biastype user"],
    ),
    (
        "cylinder-box contact",
        scene(
            geom='type="cylinder" size="0.1 0.1"',
            world='<geom name="wall" type="box" size="0.1 1 1" pos="2 0 0"/>',
        ),
        ["cylinder geom 'ball' and box geom 'wall'", 'contype="0" conaffinity="0"'],
    ),
    (
        "mesh margin",
        scene(
            extra='<asset><mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>',
            world='<geom name="rock" type="mesh" mesh="tet" pos="2 0 0" margin="0.01"/>',
        ),
        ["a margin on mesh or height-field contacts", "mesh geom 'rock'", 'margin="0"'],
    ),
    (
        "condim 1 under the elliptic cone",
        scene(option='<option cone="elliptic"/><default><geom condim="1"/></default>'),
        ['condim="1" contacts under cone="elliptic"', "sphere geom 'ball'", 'cone="pyramidal"'],
    ),
    (
        "distance sensor",
        scene(extra='<sensor><distance name="gap" geom1="ball" geom2="floor"/></sensor>'),
        ["sensor 'gap' has type geomdist", "remove the sensor"],
    ),
    (
        "user sensor",
        scene(extra='<sensor><user name="mine" dim="1" needstage="pos" datatype="real"/></sensor>'),
        ["sensor 'mine' has type user"],
    ),
    (
        "contact sensor on a site",
        scene(extra='<sensor><contact name="touching" site="tip"/></sensor>'),
        ["contact sensor 'touching' matches a site", "match geoms"],
    ),
    (
        "contact sensor on a body",
        scene(extra='<sensor><contact name="hit" body1="mass"/></sensor>'),
        ["contact sensor 'hit' matches a body"],
    ),
    (
        "flex",
        scene(
            extra='<deformable><flex name="sheet" dim="2" body="world world world" vertex="0 0 1 1 '
            '0 1 0 1 1" element="0 1 2"/></deformable>'
        ),
        ["flex 'sheet'", "no deformable bodies"],
    ),
]


def _mjx_refuses(xml: str) -> bool:
    from mujoco import mjx

    model = mujoco.MjModel.from_xml_string(xml)
    try:
        mjx.make_data(mjx.put_model(model))
    except NotImplementedError:
        return True
    return False


def _task_file(tmp_path, xml: str):
    (tmp_path / "scene.xml").write_text(xml)
    text = (
        (models_dir() / "double_integrator.toml")
        .read_text()
        .replace("double_integrator.xml", "scene.xml")
    )
    path = tmp_path / "task.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name, xml, fragments", MJX_CASES, ids=[c[0] for c in MJX_CASES])
def test_each_feature_mjx_refuses_is_one_task_error_line_at_load_time(
    name, xml, fragments, tmp_path, capsys, compile_counter
):
    assert _mjx_refuses(xml), f"MJX accepts {name}: the rule is stricter than MJX"
    before = len(compile_counter)
    path = _task_file(tmp_path, xml)
    with pytest.raises(TaskError) as info:
        load_task(path)
    message = str(info.value)
    assert "\n" not in message and "scene.xml: MJX cannot simulate this model: " in message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    # The command line: exit status 2, this one line on stderr, no traceback, nothing written.
    out = tmp_path / "out.json"
    assert main(["plan", str(path), "--quiet", "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mjx-mppi: error:") and fragments[0] in err[0], err
    assert not out.exists() and len(compile_counter) == before


def test_every_feature_found_is_named_in_the_one_line():
    xml = scene(
        option='<option solver="PGS" integrator="implicit"/>',
        actuator='<adhesion name="grip" body="mass" ctrlrange="0 1"/>',
    )
    with pytest.raises(TaskError) as info:
        model_check.check_mjx_support(mujoco.MjModel.from_xml_string(xml), "scene.xml")
    message = str(info.value)
    assert message.count("; ") == 2 and all(
        f in message for f in ('solver="PGS"', 'integrator="implicit"', "'grip'")
    )


def test_a_plugin_actuator_is_refused_because_mjx_would_silently_ignore_it():
    """MJX accepts an engine plugin and runs without it: the PID plugin actuator applies
    kp * ctrl = 10 in C MuJoCo and the bare ctrl (1) in MJX. Refused by name."""
    from mujoco import mjx

    xml = scene(
        option='<option><flag contact="disable"/></option>',
        extra=PID,
        actuator='<plugin name="pid" joint="x" plugin="mujoco.pid" instance="pid1"/>',
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.ctrl[:] = 1.0
    mujoco.mj_step(model, data)
    mjx_model = mjx.put_model(model)
    stepped = jax.jit(mjx.step)(
        mjx_model, mjx.make_data(mjx_model).replace(ctrl=np.ones(1, np.float32))
    )
    assert data.qfrc_actuator[0] == pytest.approx(10.0) and float(
        stepped.qfrc_actuator[0]
    ) == pytest.approx(1.0)
    with pytest.raises(TaskError, match="plugin instance 'pid1': remove it"):
        model_check.check_mjx_support(model, "scene.xml")


@pytest.mark.parametrize("flag", ["energy", "fwdinv"])
def test_a_diagnostic_flag_is_cleared_on_a_copy_with_one_warning(flag):
    from mujoco import mjx

    model = mujoco.MjModel.from_xml_string(
        scene(option=f'<option><flag {flag}="enable"/></option>')
    )
    with pytest.raises(NotImplementedError):
        mjx.put_model(model)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        task = make_task(model, horizon=3)
    (warning,) = caught
    assert (
        warning.category is model_check.MjxFlagWarning
        and f'<flag {flag}="enable"/> cleared' in str(warning.message)
    )
    # The user's model is untouched; the task's copy differs in that flag alone and MJX takes it.
    assert (
        model.opt.enableflags and not task.mj_model.opt.enableflags and task.mj_model is not model
    )
    assert task.mj_model.opt.disableflags == model.opt.disableflags and task.mj_model.nq == model.nq
    task.mjx_model  # noqa: B018 (builds; raised before)


@pytest.mark.parametrize("name", ["double_integrator", "dubins_car"])
def test_the_bundled_scenes_pass_unchanged_and_without_warnings(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        task = load_task(name)
        model = task.mj_model
        assert model_check.check_mjx_support(model, name) is model


def test_a_model_with_contacts_mjx_supports_passes():
    xml = scene(world='<geom name="wall" type="box" size="0.1 1 1" pos="2 0 0"/>')
    assert not _mjx_refuses(xml)
    model = mujoco.MjModel.from_xml_string(xml)
    assert model_check.check_mjx_support(model, "scene.xml") is model


def test_put_model_applies_the_rules_and_turns_what_they_miss_into_one_task_error_line(monkeypatch):
    """``Task.mjx_model_for("jax")``: the rules (a task loaded for the Warp backend was not
    checked against them), and behind them MJX's own refusal as the backstop."""
    model = mujoco.MjModel.from_xml_string(scene(option='<option solver="PGS"/>'))
    with pytest.raises(
        TaskError,
        match=r'^scene.xml: MJX cannot simulate this model: <option solver="PGS">: use '
        r'solver="Newton"',
    ):
        model_check.put_model(model, "scene.xml")
    monkeypatch.setattr(
        model_check, "mjx_problems", lambda m, backend="jax": []
    )  # a feature the rules miss
    with pytest.raises(
        TaskError, match=r"^scene.xml: MJX cannot simulate this model: mjtSolver.mjSOL_PGS$"
    ):
        model_check.put_model(model, "scene.xml")


@pytest.mark.e2e
def test_the_command_line_prints_the_cleared_flag_once_and_plans(tmp_path, capsys):
    path = _task_file(
        tmp_path,
        scene(option='<option timestep="0.1"><flag energy="enable" contact="disable"/></option>'),
    )
    out = tmp_path / "plan.json"
    assert (
        main(
            [
                "plan",
                str(path),
                "--samples",
                "8",
                "--iterations",
                "1",
                "--horizon",
                "3",
                "--step-size",
                "mppi",
                "--quiet",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err.splitlines()
    warnings_printed = [line for line in err if "mjx-mppi: warning:" in line]
    assert warnings_printed == [
        f'mjx-mppi: warning: {path.parent / "scene.xml"}: <flag energy="enable"/> cleared: MJX '
        "cannot compute it and it changes no trajectory (remove it from the MJCF to silence this)"
    ]
    assert json.loads(out.read_text())["iterations"] == 1


# Models MuJoCo's compiler accepts but no planner can use: refused at load with the fix.
# (name, MJCF, fragments of the one-line message: the field and the fix)
DEGENERATE_CASES = [
    (
        "timestep zero",
        scene(option='<option timestep="0"/>'),
        ['<option timestep="0">', 'timestep="0.01"'],
    ),
    (
        "timestep negative",
        scene(option='<option timestep="-0.01"/>'),
        ['<option timestep="-0.01">', "positive number"],
    ),
    (
        "NaN gravity",
        scene(option='<option gravity="0 0 nan"/>'),
        ["the MJCF contains a NaN", "give every attribute a number"],
    ),
    (
        "NaN mass, dropped by the compiler",
        scene(geom='type="sphere" size="0.1" mass="nan"'),
        ["the MJCF contains a NaN"],
    ),
    (
        "noslip",
        scene(option='<option noslip_iterations="10"/>'),
        ['noslip_iterations="10"', "remove it"],
    ),
    (
        "nominal diverges",
        scene(
            actuator='<motor name="u" joint="x" gear="1e12" ctrlrange="-1 1"/>',
            option='<option timestep="0.1"/>',
        ).replace("<actuator>", '<actuator><motor name="push" joint="x" gear="1e12"/>'),
        [
            "diverges from the start under the nominal controls at step 1",
            "mjWARN_BADQACC",
            "lower fixed_controls (push = 1)",
        ],
    ),
]


def _fixed_push(text: str) -> str:
    return text + "\n[fixed_controls]\npush = 1.0\n"


@pytest.mark.parametrize(
    "name, xml, fragments", DEGENERATE_CASES, ids=[c[0] for c in DEGENERATE_CASES]
)
def test_a_degenerate_model_is_one_task_error_line_at_load_time(
    name, xml, fragments, tmp_path, capfd, compile_counter
):
    path = _task_file(tmp_path, xml)
    if 'name="push"' in xml:
        path.write_text(_fixed_push(path.read_text()))
    (tmp_path / "keep.txt").write_text("a file of the user's")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(TaskError) as info:
        load_task(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(tmp_path)), message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    out = tmp_path / "out.json"
    assert main(["plan", str(path), "--quiet", "--json", str(out)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mjx-mppi: error:") and fragments[0] in err[0], err
    # Nothing printed by MuJoCo itself, no MUJOCO_LOG.TXT, no file written or changed.
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before and len(
        compile_counter
    ) == 0


def test_nan_in_a_compiled_model_is_named_by_field_and_element():
    """A model built in Python (no XML, so no compiler warning) with a NaN gear."""
    model = mujoco.MjModel.from_xml_string(scene())
    model.actuator_gear[0, 0] = np.nan
    with pytest.raises(
        TaskError,
        match=r"^m.xml: the compiled model has NaN in actuator_gear\[0\] \(actuator 'u'\); give",
    ):
        model_check.check_numbers(model, "m.xml")
    model.actuator_gear[0, 0] = 1.0
    model.opt.timestep = 0.0
    with pytest.raises(TaskError, match='timestep="0"'):
        make_task(model, horizon=2)


def test_mjx_ignores_noslip_so_the_rollouts_would_not_match_c_mujoco():
    """A box pushed below its friction limit creeps on soft contacts; noslip stops the creep in
    C MuJoCo, and MJX steps as if it were absent: hence the rule."""
    from mujoco import mjx

    xml = """<mujoco><option timestep="0.01" noslip_iterations="{n}"/><worldbody>
      <geom type="plane" size="5 5 .1"/>
      <body pos="0 0 0.1"><joint name="x" type="slide" axis="1 0 0"/>
      <joint type="slide" axis="0 0 1"/>
      <geom type="box" size=".1 .1 .1" mass="1"/></body></worldbody>
      <actuator><motor joint="x" ctrlrange="-1 1"/></actuator></mujoco>"""
    velocity = {}
    for n in (0, 10):
        model = mujoco.MjModel.from_xml_string(xml.format(n=n))
        data = mujoco.MjData(model)
        data.ctrl[0] = 1.0
        for _ in range(20):
            mujoco.mj_step(model, data)
        velocity[n] = data.qvel[0]
    mjx_model = mjx.put_model(mujoco.MjModel.from_xml_string(xml.format(n=10)))
    mjx_data = mjx.make_data(mjx_model).replace(ctrl=np.ones(1, np.float32))
    step = jax.jit(mjx.step)
    for _ in range(20):
        mjx_data = step(mjx_model, mjx_data)
    assert abs(velocity[10]) < 1e-12 < 1e-4 < velocity[0]
    assert float(mjx_data.qvel[0]) == pytest.approx(velocity[0], rel=1e-3)
    with pytest.raises(TaskError, match='noslip_iterations="10"'):
        model_check.check_mjx_support(mujoco.MjModel.from_xml_string(xml.format(n=10)), "box.xml")


def test_step_or_divergence_reports_what_c_mujoco_does_to_a_diverged_state(
    tmp_path, capfd, monkeypatch
):
    """The claim of DIVERGENCE, checked on C MuJoCo itself: a force of 1e12 N on 1 kg gives a
    "huge" acceleration (> mjMAXVAL = 1e10), and MuJoCo resets the state to qpos0 (here 0, from
    qpos = 2) and carries on; a control above 1e10 is zeroed. Quietly: no stderr, no log file."""
    monkeypatch.chdir(tmp_path)
    model = mujoco.MjModel.from_xml_string(
        scene(actuator='<motor name="u" joint="x" gear="1e12"/>')
    )
    data = mujoco.MjData(model)
    with model_check.quiet_mujoco_warnings() as messages:
        data.qpos[0] = 2.0
        assert model_check.step_or_divergence(model, data) is None  # ctrl 0: a normal step
        data.ctrl[0] = 1.0
        problem = model_check.step_or_divergence(model, data)
        assert "mjWARN_BADQACC" in problem and "reset the state to qpos0" in problem
        assert (
            abs(data.qpos[0]) < 1e-3
        )  # reset to qpos0 = 0 (and one step of gravity-free motion from rest)
        data.ctrl[0] = 1e11
        assert "mjWARN_BADCTRL" in model_check.step_or_divergence(model, data)
    assert len(messages) == 2 and "QACC" in messages[0] and "CTRL" in messages[1]
    assert capfd.readouterr().err == "" and list(tmp_path.iterdir()) == []
