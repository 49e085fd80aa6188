"""A generated corpus of malformed inputs, each rejected before any compilation.

Every case goes through the Python API (a ``ConfigError``, the project's ``ValueError``
subclass, naming the field) and the CLI (exit status 2, one line on stderr, nothing written
to the output path). No XLA compilation may happen while the corpus runs.
"""

import re
import shutil
from pathlib import Path

import pytest

from mjx_mppi.cli import main
from mjx_mppi.errors import ConfigError
from mjx_mppi import load_task, models_dir

DI = (models_dir() / "double_integrator.toml").read_text()
DUBINS = (models_dir() / "dubins_car.toml").read_text()


def sub(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


# (name, base task text, edit, expected fragment of the message)
TASK_CASES = [
    ("unknown top-level key", DI, lambda s: "speed = 3\n" + s, "unknown key 'speed'"),
    ("unknown key in cost", DI, lambda s: sub(s, "[cost]", "[cost]\nweight = 1"), "unknown key 'weight' in [cost]"),
    ("unknown key in start", DI, lambda s: sub(s, "[start]", "[start]\nact = [0]"), "unknown key 'act' in [start]"),
    ("start ctrl wrong length", DI, lambda s: sub(s, "[start]", "[start]\nctrl = [0.0, 0.0]"), "start.ctrl must be 1 finite number (one per decision actuator"),
    ("start ctrl outside the box", DI, lambda s: sub(s, "[start]", "[start]\nctrl = [1.5]"), "start.ctrl[0][0] = 1.5 lies outside the control box [-1, 1]"),
    ("unknown key in bounds", DI, lambda s: sub(s, "[bounds]", "[bounds]\nctrl_lower = [0]"), "in [bounds]"),
    ("unknown key in obstacles", DI, lambda s: sub(s, "[obstacles]", "[obstacles]\nnames = []"), "in [obstacles]"),
    ("unknown key in planner", DI, lambda s: sub(s, "[planner]", "[planner]\nlearning_rate = 1"), "in [planner]"),
    ("unknown key in mpc", DUBINS, lambda s: sub(s, "[mpc]", "[mpc]\nsteps = 3"), "in [mpc]"),
    ("start not a table", DI, lambda s: "start = 3\n" + sub(s, "[start]\nqpos = [2.5]\nqvel = [0.0]\n", ""), "[start] must be a table"),
    ("horizon zero", DI, lambda s: sub(s, "horizon = 10", "horizon = 0"), "horizon must be a positive integer"),
    ("horizon negative", DI, lambda s: sub(s, "horizon = 10", "horizon = -3"), "horizon must be a positive integer"),
    ("horizon string", DI, lambda s: sub(s, "horizon = 10", 'horizon = "10"'), "horizon must be a positive integer"),
    ("horizon float", DI, lambda s: sub(s, "horizon = 10", "horizon = 2.5"), "horizon must be a positive integer"),
    ("horizon missing", DI, lambda s: sub(s, "horizon = 10\n", ""), "missing required key 'horizon'"),
    ("model missing", DI, lambda s: sub(s, 'model = "double_integrator.xml"\n', ""), "missing required key 'model'"),
    ("model not a string", DI, lambda s: sub(s, 'model = "double_integrator.xml"', "model = 3"), "'model' must be a string"),
    ("model file missing", DI, lambda s: sub(s, 'model = "double_integrator.xml"', 'model = "nowhere.xml"'), "does not exist"),
    ("TOML syntax", DI, lambda s: sub(s, "[start]", "[start"), "not valid TOML"),
    ("qpos wrong length", DI, lambda s: sub(s, "qpos = [2.5]", "qpos = [2.5, 0.0]"), "start.qpos has length 2, expected 1"),
    ("qvel wrong length", DI, lambda s: sub(s, "qvel = [0.0]", "qvel = []"), "start.qvel has length 0, expected 1"),
    ("qpos_weight wrong length", DI, lambda s: sub(s, "qpos_weight = [1.0]", "qpos_weight = [1.0, 1.0]"), "cost.qpos_weight has length 2"),
    ("dubins qpos_weight wrong length", DUBINS, lambda s: sub(s, "qpos_weight = [1.0, 1.0, 0.01]", "qpos_weight = [1.0, 1.0]"), "cost.qpos_weight has length 2, expected 3"),
    ("control_weight wrong length", DI, lambda s: sub(s, "control_weight = [1.0]", "control_weight = [1.0, 2.0]"), "cost.control_weight has length 2"),
    ("target is a string", DI, lambda s: sub(s, "qpos_target = [0.0]", 'qpos_target = "origin"'), "cost.qpos_target must be a list"),
    ("weight is a table", DI, lambda s: sub(s, "qvel_weight = [1.0]", "qvel_weight = {a = 1}"), "cost.qvel_weight must be a list"),
    ("start nan", DI, lambda s: sub(s, "qpos = [2.5]", "qpos = [nan]"), "start.qpos contains"),
    ("start inf", DI, lambda s: sub(s, "qvel = [0.0]", "qvel = [inf]"), "start.qvel contains"),
    ("weight inf", DI, lambda s: sub(s, "qpos_weight = [1.0]", "qpos_weight = [inf]"), "cost.qpos_weight contains"),
    ("weight negative", DI, lambda s: sub(s, "qpos_weight = [1.0]", "qpos_weight = [-1.0]"), "cost.qpos_weight has negative"),
    ("control weight negative", DI, lambda s: sub(s, "control_weight = [1.0]", "control_weight = [-0.1]"), "cost.control_weight has negative"),
    ("qpos lower > upper", DI, lambda s: sub(s, "qpos_lower = [-5.0]", "qpos_lower = [6.0]"), "bounds.qpos_lower[0] = 6.0 is greater than"),
    ("qvel lower > upper", DI, lambda s: sub(s, "qvel_upper = [1.0]", "qvel_upper = [-2.0]"), "bounds.qvel_lower[0] = -1.0 is greater than"),
    ("bound nan", DI, lambda s: sub(s, "qpos_upper = [5.0]", "qpos_upper = [nan]"), "bounds.qpos_upper contains NaN"),
    ("start outside qpos bounds", DI, lambda s: sub(s, "qpos = [2.5]", "qpos = [5.5]"), "start.qpos[0] = 5.5 lies outside"),
    ("start outside qvel bounds", DI, lambda s: sub(s, "qvel = [0.0]", "qvel = [-1.5]"), "start.qvel[0] = -1.5 lies outside"),
    ("control mode unknown", DI, lambda s: sub(s, 'controls = "reject"', 'controls = "saturate"'), "bounds.controls must be one of"),
    ("control mode number", DI, lambda s: sub(s, 'controls = "reject"', "controls = 3"), "bounds.controls must be one of"),
    ("body unknown", DI, lambda s: sub(s, 'body = "mass"', 'body = "cart"'), "body 'cart' does not exist"),
    ("body number", DI, lambda s: sub(s, 'body = "mass"', "body = 5"), "body must be a body name"),
    ("obstacle name unknown", DUBINS, lambda s: sub(s, "geoms = []", 'geoms = ["tree"]'), "obstacles.geoms"),
    ("obstacle prefix matches nothing", DUBINS, lambda s: sub(s, 'prefixes = ["pillar_"]', 'prefixes = ["rock_"]'), "obstacles.prefixes"),
    ("obstacle names a string", DUBINS, lambda s: sub(s, "geoms = []", 'geoms = "pillar_centre"'), "obstacles.geoms must be a list"),
    ("margin negative", DUBINS, lambda s: sub(s, "margin = 0.0", "margin = -0.1"), "obstacles.margin must be"),
    ("margin nan", DUBINS, lambda s: sub(s, "margin = 0.0", "margin = nan"), "obstacles.margin must be"),
    ("fixed control unknown actuator", DUBINS, lambda s: sub(s, "forward = 4.0", "throttle = 4.0"), "fixed_controls.throttle: no actuator"),
    ("fixed control string", DUBINS, lambda s: sub(s, "forward = 4.0", 'forward = "fast"'), "fixed_controls.forward must be a finite number"),
    ("fixed control nan", DUBINS, lambda s: sub(s, "forward = 4.0", "forward = nan"), "fixed_controls.forward must be a finite number"),
    ("temperature zero", DI, lambda s: sub(s, "temperature = 1.0", "temperature = 0.0"), "temperature must be"),
    ("temperature inf", DI, lambda s: sub(s, "temperature = 1.0", "temperature = inf"), "temperature must be"),
    ("sigma negative", DI, lambda s: sub(s, "sigma = 0.01", "sigma = -0.01"), "sigma must be"),
    ("sigma string", DI, lambda s: sub(s, "sigma = 0.01", 'sigma = "small"'), "sigma must be"),
    ("odd samples with antithetic", DI, lambda s: sub(s, "num_samples = 1000", "num_samples = 999"), "num_samples must be even"),
    ("one sample", DI, lambda s: sub(s, "num_samples = 1000", "num_samples = 1"), "num_samples must be an integer >= 2"),
    ("iterations zero", DI, lambda s: sub(s, "iterations = 2000", "iterations = 0"), "iterations must be an integer >= 1"),
    ("step size unknown", DI, lambda s: sub(s, 'step_size = "lipschitz"', 'step_size = "armijo"'), "step_size must be one of"),
    ("tolerance negative", DI, lambda s: sub(s, "tolerance = 0.0", "tolerance = -1.0"), "tolerance must be"),
    ("seed negative", DI, lambda s: sub(s, "seed = 0", "seed = -4"), "seed must be an integer >= 0"),
    ("antithetic string", DI, lambda s: sub(s, "antithetic = true", 'antithetic = "yes"'), "antithetic must be true or false"),
    ("backend unknown", DI, lambda s: sub(s, "[planner]", '[planner]\nbackend = "cuda"'), "backend must be one of"),
    ("control period zero", DI, lambda s: s + "\n[controls]\nperiod = 0\n", "controls.period must be an integer >= 1"),
    ("unknown key in controls", DI, lambda s: s + "\n[controls]\nrate = 2\n", "unknown key 'rate' in [controls]"),
    ("spline unknown", DI, lambda s: s + '\n[controls]\nspline = "quintic"\nknots = 4\n', "spline must be one of"),
    ("linear spline one knot", DI, lambda s: s + '\n[controls]\nspline = "linear"\nknots = 1\n', "knots (spline='linear') must be an integer >= 2"),
    ("knots twice", DI, lambda s: sub(s, "[planner]", "[planner]\nknots = 4") + "\n[controls]\nknots = 4\n", "knots is given in [controls] and in [planner]"),
    ("horizon seconds not a multiple", DI, lambda s: sub(s, "horizon = 10\n", "") + "\n[controls]\nperiod = 2\nhorizon_seconds = 5.0\n", "controls.horizon_seconds must be a positive multiple of the control period 2 s"),
    ("horizon twice", DI, lambda s: s + "\n[controls]\nhorizon_seconds = 10.0\n", "give the horizon once"),
    ("mpc max_steps zero", DUBINS, lambda s: sub(s, "max_steps = 50", "max_steps = 0"), "max_steps must be an integer >= 1"),
    ("mpc tolerance negative", DUBINS, lambda s: sub(s, "goal_tolerance = 2.0", "goal_tolerance = -2.0"), "goal_tolerance must be"),
]

MJCF_CASES = [
    ("broken XML", "<mujoco><worldbody>", "MuJoCo rejected the MJCF"),
    ("not MJCF", "<html><body>hello</body></html>", "MuJoCo rejected the MJCF"),
    ("empty file", "", "MuJoCo rejected the MJCF"),
    ("unknown attribute", '<mujoco><worldbody><body><joint type="slide" springy="1"/><geom size=".1"/></body></worldbody></mujoco>', "springy"),
    ("no actuators", '<mujoco><worldbody><body><joint type="slide"/><geom size=".1"/></body></worldbody></mujoco>', "no actuators"),
]


def materialise(tmp_path: Path, text: str) -> Path:
    for name in ("double_integrator.xml", "dubins_car.xml"):
        shutil.copy(models_dir() / name, tmp_path / name)
    path = tmp_path / "task.toml"
    path.write_text(text)
    return path


def check_cli(argv, expected, capsys, output: Path):
    assert main(argv + ["--json", str(output), "--quiet"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mjx-mppi: error:"), err
    assert expected in lines[0]
    assert not output.exists()


def test_corpus_has_the_listed_cases_each_distinct_and_each_malformed():
    # 69 task-file edits, 5 MJCF files, 20 command lines, as listed above: a case lost (a
    # duplicated id, an edit list cut short) changes these counts.
    assert (len(TASK_CASES), len(MJCF_CASES), len(CLI_CASES)) == (69, 5, 20)
    for cases in (TASK_CASES, MJCF_CASES, CLI_CASES):
        assert len({case[0] for case in cases}) == len(cases), "duplicate case names"
    # Every edit changes its base text (a no-op edit would test the valid file) and no two
    # edits produce the same file.
    edited = [edit(base) for _, base, edit, _ in TASK_CASES]
    assert all(text not in (DI, DUBINS) for text in edited)
    assert len(set(edited)) == len(edited)
    assert len({xml for _, xml, _ in MJCF_CASES}) == len(MJCF_CASES)
    assert len({tuple(argv) for _, argv, _ in CLI_CASES}) == len(CLI_CASES)


@pytest.mark.parametrize("name, base, edit, expected", TASK_CASES, ids=[c[0] for c in TASK_CASES])
def test_malformed_task_file(name, base, edit, expected, tmp_path, capsys, compile_counter):
    before = len(compile_counter)
    path = materialise(tmp_path, edit(base))
    with pytest.raises(ConfigError) as info:
        load_task(path)
    message = str(info.value)
    assert expected in message and str(path) in message
    command = "mpc" if "[mpc]" in base else "plan"
    check_cli([command, str(path)], expected, capsys, tmp_path / "out.json")
    assert len(compile_counter) == before, "a malformed input triggered compilation"


@pytest.mark.parametrize("name, xml, expected", MJCF_CASES, ids=[c[0] for c in MJCF_CASES])
def test_malformed_mjcf(name, xml, expected, tmp_path, capsys, compile_counter):
    before = len(compile_counter)
    path = materialise(tmp_path, DI.replace("double_integrator.xml", "scene.xml"))
    (tmp_path / "scene.xml").write_text(xml)
    with pytest.raises(ConfigError) as info:
        load_task(path)
    assert expected in str(info.value) and "scene.xml" in str(info.value)
    check_cli(["plan", str(path)], expected, capsys, tmp_path / "out.json")
    assert len(compile_counter) == before


CLI_CASES = [
    ("samples zero", ["plan", "double_integrator", "--samples", "0"], "num_samples must be an integer >= 2"),
    ("temperature nan", ["plan", "double_integrator", "--temperature", "nan"], "temperature must be"),
    ("eta negative", ["plan", "double_integrator", "--step-size", "fixed", "--eta", "-1"], "eta must be"),
    ("iterations zero", ["plan", "double_integrator", "--iterations", "0"], "iterations must be"),
    ("unknown task", ["plan", "no_such_scene"], "unknown task 'no_such_scene'"),
    ("record in missing dir", ["plan", "double_integrator", "--record", "/no/such/dir/x.rrd"], "does not exist"),
    ("record read-only", ["plan", "double_integrator", "--record", "/proc/x.rrd"], "not writable"),
    ("record is a directory", ["plan", "double_integrator", "--record", "/tmp"], "is a directory"),
    ("mpc max steps zero", ["mpc", "dubins_car", "--max-steps", "0"], "max_steps must be"),
    ("mpc tolerance negative", ["mpc", "dubins_car", "--goal-tolerance", "-1"], "goal_tolerance must be"),
    ("logged samples negative", ["mpc", "dubins_car", "--max-logged-samples", "-1"], "--max-logged-samples must be >= 0"),
    ("horizon zero", ["plan", "double_integrator", "--horizon", "0"], "--horizon must be an integer >= 1"),
    ("initial ctrl not numbers", ["plan", "double_integrator", "--initial-ctrl", "up"], "--initial-ctrl must be 1 comma-separated number (one per"),
    ("initial ctrl wrong count", ["mpc", "dubins_car", "--initial-ctrl", "0,0"], "--initial-ctrl must be 1 finite number (one per"),
    ("initial ctrl outside the box", ["plan", "double_integrator", "--initial-ctrl", "-2"], "use controls = \"clip\""),
    ("knots beyond the horizon", ["plan", "double_integrator", "--knots", "11"], "knots (11) cannot exceed the horizon T = 10"),
    ("knots zero", ["plan", "double_integrator", "--knots", "0"], "knots must be an integer >= 1"),
    ("spline without knots", ["plan", "double_integrator", "--spline", "cubic"], "spline='cubic' needs knots"),
    ("control period zero", ["mpc", "dubins_car", "--control-period", "0"], "--control-period must be an integer >= 1"),
    ("warp with sharding", ["plan", "dubins_car", "--backend", "warp", "--shard-samples"], "not supported with backend='warp'"),
]


@pytest.mark.parametrize("name, argv, expected", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_malformed_command_line(name, argv, expected, tmp_path, capsys, compile_counter):
    before = len(compile_counter)
    check_cli(argv, expected, capsys, tmp_path / "out.json")
    assert len(compile_counter) == before


def _zero_sigma_in_a_real_process(out, run):
    import sys

    return run([sys.executable, "-m", "mjx_mppi.cli", "plan", "double_integrator", "--sigma", "0", "--json", str(out / "x.json")],
               text=True, timeout=600)


@pytest.mark.background.with_args(_zero_sigma_in_a_real_process)
def test_cli_exit_status_in_a_real_process(background):
    result, tmp_path = background
    out = tmp_path / "x.json"
    assert result.returncode == 2 and not out.exists()
    assert re.fullmatch(r"mjx-mppi: error: sigma must be [^\n]+\n", result.stderr.split("warp\n")[-1])
