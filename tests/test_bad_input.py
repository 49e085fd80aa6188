"""A generated corpus of malformed inputs, each rejected before any compilation.

Every case goes through the Python API (a ``ConfigError``, the project's ``ValueError``
subclass, naming the field) and the CLI (exit status 2, one line on stderr, nothing written
to the output path). No XLA compilation may happen while the corpus runs.
"""

import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from mjx_mppi import ConfigError, load_settings, load_task
from mjx_mppi.cli._main import main
from mjx_mppi.tasks import models_dir

DI = (models_dir() / "double_integrator.toml").read_text()
DUBINS = (models_dir() / "dubins_car.toml").read_text()


@pytest.fixture(autouse=True)
def eight_gib_free(monkeypatch):
    """Every size case is refused against the same free memory on any machine: 8 GiB."""
    from mjx_mppi import _memory as memory

    monkeypatch.setattr(memory, "host_free_bytes", lambda: 8 * 2**30)


def sub(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


# (name, base task text, edit, expected fragment of the message)
TASK_CASES = [
    ("unknown top-level key", DI, lambda s: "speed = 3\n" + s, "unknown key 'speed'"),
    (
        "unknown key in cost",
        DI,
        lambda s: sub(s, "[cost]", "[cost]\nweight = 1"),
        "unknown key 'weight' in [cost]",
    ),
    (
        "unknown key in start",
        DI,
        lambda s: sub(s, "[start]", "[start]\nact = [0]"),
        "unknown key 'act' in [start]",
    ),
    (
        "start ctrl wrong length",
        DI,
        lambda s: sub(s, "[start]", "[start]\nctrl = [0.0, 0.0]"),
        "start.ctrl must be 1 finite number (one per decision actuator",
    ),
    (
        "start ctrl outside the box",
        DI,
        lambda s: sub(s, "[start]", "[start]\nctrl = [1.5]"),
        "start.ctrl[0][0] = 1.5 lies outside the control box [-1, 1]",
    ),
    (
        "unknown key in bounds",
        DI,
        lambda s: sub(s, "[bounds]", "[bounds]\nctrl_lower = [0]"),
        "in [bounds]",
    ),
    (
        "unknown key in obstacles",
        DI,
        lambda s: sub(s, "[obstacles]", "[obstacles]\nnames = []"),
        "in [obstacles]",
    ),
    (
        "unknown key in planner",
        DI,
        lambda s: sub(s, "[planner]", "[planner]\nlearning_rate = 1"),
        "in [planner]",
    ),
    ("unknown key in mpc", DUBINS, lambda s: sub(s, "[mpc]", "[mpc]\nsteps = 3"), "in [mpc]"),
    (
        "start not a table",
        DI,
        lambda s: "start = 3\n" + sub(s, "[start]\nqpos = [2.5]\nqvel = [0.0]\n", ""),
        "[start] must be a table",
    ),
    (
        "horizon zero",
        DI,
        lambda s: sub(s, "horizon = 10", "horizon = 0"),
        "horizon must be a positive integer",
    ),
    (
        "horizon negative",
        DI,
        lambda s: sub(s, "horizon = 10", "horizon = -3"),
        "horizon must be a positive integer",
    ),
    (
        "horizon string",
        DI,
        lambda s: sub(s, "horizon = 10", 'horizon = "10"'),
        "horizon must be a positive integer",
    ),
    (
        "horizon float",
        DI,
        lambda s: sub(s, "horizon = 10", "horizon = 2.5"),
        "horizon must be a positive integer",
    ),
    (
        "horizon missing",
        DI,
        lambda s: sub(s, "horizon = 10\n", ""),
        "missing required key 'horizon'",
    ),
    (
        "model missing",
        DI,
        lambda s: sub(s, 'model = "double_integrator.xml"\n', ""),
        "missing required key 'model'",
    ),
    (
        "model not a string",
        DI,
        lambda s: sub(s, 'model = "double_integrator.xml"', "model = 3"),
        "'model' must be a string",
    ),
    (
        "model file missing",
        DI,
        lambda s: sub(s, 'model = "double_integrator.xml"', 'model = "nowhere.xml"'),
        "does not exist",
    ),
    ("TOML syntax", DI, lambda s: sub(s, "[start]", "[start"), "not valid TOML"),
    (
        "qpos wrong length",
        DI,
        lambda s: sub(s, "qpos = [2.5]", "qpos = [2.5, 0.0]"),
        "start.qpos has length 2, expected 1",
    ),
    (
        "qvel wrong length",
        DI,
        lambda s: sub(s, "qvel = [0.0]", "qvel = []"),
        "start.qvel has length 0, expected 1",
    ),
    (
        "qpos_weight wrong length",
        DI,
        lambda s: sub(s, "qpos_weight = [1.0]", "qpos_weight = [1.0, 1.0]"),
        "cost.qpos_weight has length 2",
    ),
    (
        "dubins qpos_weight wrong length",
        DUBINS,
        lambda s: sub(s, "qpos_weight = [1.0, 1.0, 0.01]", "qpos_weight = [1.0, 1.0]"),
        "cost.qpos_weight has length 2, expected 3",
    ),
    (
        "control_weight wrong length",
        DI,
        lambda s: sub(s, "control_weight = [1.0]", "control_weight = [1.0, 2.0]"),
        "cost.control_weight has length 2",
    ),
    (
        "target is a string",
        DI,
        lambda s: sub(s, "qpos_target = [0.0]", 'qpos_target = "origin"'),
        "cost.qpos_target must be a list",
    ),
    (
        "weight is a table",
        DI,
        lambda s: sub(s, "qvel_weight = [1.0]", "qvel_weight = {a = 1}"),
        "cost.qvel_weight must be a list",
    ),
    ("start nan", DI, lambda s: sub(s, "qpos = [2.5]", "qpos = [nan]"), "start.qpos contains"),
    ("start inf", DI, lambda s: sub(s, "qvel = [0.0]", "qvel = [inf]"), "start.qvel contains"),
    (
        "weight inf",
        DI,
        lambda s: sub(s, "qpos_weight = [1.0]", "qpos_weight = [inf]"),
        "cost.qpos_weight contains",
    ),
    (
        "weight negative",
        DI,
        lambda s: sub(s, "qpos_weight = [1.0]", "qpos_weight = [-1.0]"),
        "cost.qpos_weight has negative",
    ),
    (
        "control weight negative",
        DI,
        lambda s: sub(s, "control_weight = [1.0]", "control_weight = [-0.1]"),
        "cost.control_weight has negative",
    ),
    (
        "qpos lower > upper",
        DI,
        lambda s: sub(s, "qpos_lower = [-5.0]", "qpos_lower = [6.0]"),
        "bounds.qpos_lower[0] = 6.0 is greater than",
    ),
    (
        "qvel lower > upper",
        DI,
        lambda s: sub(s, "qvel_upper = [1.0]", "qvel_upper = [-2.0]"),
        "bounds.qvel_lower[0] = -1.0 is greater than",
    ),
    (
        "bound nan",
        DI,
        lambda s: sub(s, "qpos_upper = [5.0]", "qpos_upper = [nan]"),
        "bounds.qpos_upper contains NaN",
    ),
    (
        "start outside qpos bounds",
        DI,
        lambda s: sub(s, "qpos = [2.5]", "qpos = [5.5]"),
        "start.qpos[0] = 5.5 lies outside",
    ),
    (
        "start outside qvel bounds",
        DI,
        lambda s: sub(s, "qvel = [0.0]", "qvel = [-1.5]"),
        "start.qvel[0] = -1.5 lies outside",
    ),
    (
        "control mode unknown",
        DI,
        lambda s: sub(s, 'controls = "reject"', 'controls = "saturate"'),
        "bounds.controls must be one of",
    ),
    (
        "control mode number",
        DI,
        lambda s: sub(s, 'controls = "reject"', "controls = 3"),
        "bounds.controls must be one of",
    ),
    (
        "body unknown",
        DI,
        lambda s: sub(s, 'body = "mass"', 'body = "cart"'),
        "body 'cart' does not exist",
    ),
    ("body number", DI, lambda s: sub(s, 'body = "mass"', "body = 5"), "body must be a body name"),
    (
        "obstacle name unknown",
        DUBINS,
        lambda s: sub(s, "geoms = []", 'geoms = ["tree"]'),
        "obstacles.geoms",
    ),
    (
        "obstacle prefix matches nothing",
        DUBINS,
        lambda s: sub(s, 'prefixes = ["pillar_"]', 'prefixes = ["rock_"]'),
        "obstacles.prefixes",
    ),
    (
        "obstacle names a string",
        DUBINS,
        lambda s: sub(s, "geoms = []", 'geoms = "pillar_centre"'),
        "obstacles.geoms must be a list",
    ),
    (
        "margin negative",
        DUBINS,
        lambda s: sub(s, "margin = 0.0", "margin = -0.1"),
        "obstacles.margin must be",
    ),
    (
        "margin nan",
        DUBINS,
        lambda s: sub(s, "margin = 0.0", "margin = nan"),
        "obstacles.margin must be",
    ),
    (
        "fixed control unknown actuator",
        DUBINS,
        lambda s: sub(s, "forward = 4.0", "throttle = 4.0"),
        "fixed_controls.throttle: no actuator",
    ),
    (
        "fixed control string",
        DUBINS,
        lambda s: sub(s, "forward = 4.0", 'forward = "fast"'),
        "fixed_controls.forward must be a finite number",
    ),
    (
        "fixed control nan",
        DUBINS,
        lambda s: sub(s, "forward = 4.0", "forward = nan"),
        "fixed_controls.forward must be a finite number",
    ),
    (
        "temperature zero",
        DI,
        lambda s: sub(s, "temperature = 1.0", "temperature = 0.0"),
        "temperature must be",
    ),
    (
        "temperature inf",
        DI,
        lambda s: sub(s, "temperature = 1.0", "temperature = inf"),
        "temperature must be",
    ),
    ("sigma negative", DI, lambda s: sub(s, "sigma = 0.01", "sigma = -0.01"), "sigma must be"),
    ("sigma string", DI, lambda s: sub(s, "sigma = 0.01", 'sigma = "small"'), "sigma must be"),
    (
        "odd samples with antithetic",
        DI,
        lambda s: sub(s, "num_samples = 1000", "num_samples = 999"),
        "num_samples must be even",
    ),
    (
        "one sample",
        DI,
        lambda s: sub(s, "num_samples = 1000", "num_samples = 1"),
        "num_samples must be an integer >= 2",
    ),
    (
        "iterations zero",
        DI,
        lambda s: sub(s, "iterations = 2000", "iterations = 0"),
        "iterations must be an integer >= 1",
    ),
    (
        "step size unknown",
        DI,
        lambda s: sub(s, 'step_size = "lipschitz"', 'step_size = "armijo"'),
        "step_size must be one of",
    ),
    (
        "tolerance negative",
        DI,
        lambda s: sub(s, "tolerance = 0.0", "tolerance = -1.0"),
        "tolerance must be",
    ),
    (
        "seed negative",
        DI,
        lambda s: sub(s, "seed = 0", "seed = -4"),
        "seed must be an integer >= 0",
    ),
    (
        "antithetic string",
        DI,
        lambda s: sub(s, "antithetic = true", 'antithetic = "yes"'),
        "antithetic must be true or false",
    ),
    (
        "backend unknown",
        DI,
        lambda s: sub(s, "[planner]", '[planner]\nbackend = "cuda"'),
        "backend must be one of",
    ),
    (
        "control period zero",
        DI,
        lambda s: s + "\n[controls]\nperiod = 0\n",
        "controls.period must be an integer >= 1",
    ),
    (
        "unknown key in controls",
        DI,
        lambda s: s + "\n[controls]\nrate = 2\n",
        "unknown key 'rate' in [controls]",
    ),
    (
        "spline unknown",
        DI,
        lambda s: s + '\n[controls]\nspline = "quintic"\nknots = 4\n',
        "spline must be one of",
    ),
    (
        "linear spline one knot",
        DI,
        lambda s: s + '\n[controls]\nspline = "linear"\nknots = 1\n',
        "knots (spline='linear') must be an integer >= 2",
    ),
    (
        "knots twice",
        DI,
        lambda s: sub(s, "[planner]", "[planner]\nknots = 4") + "\n[controls]\nknots = 4\n",
        "knots is given in [controls] and in [planner]",
    ),
    (
        "horizon seconds not a multiple",
        DI,
        lambda s: (
            sub(s, "horizon = 10\n", "") + "\n[controls]\nperiod = 2\nhorizon_seconds = 5.0\n"
        ),
        "controls.horizon_seconds must be a positive multiple of the control period 2 s",
    ),
    (
        "horizon twice",
        DI,
        lambda s: s + "\n[controls]\nhorizon_seconds = 10.0\n",
        "give the horizon once",
    ),
    (
        "mpc max_steps zero",
        DUBINS,
        lambda s: sub(s, "max_steps = 50", "max_steps = 0"),
        "max_steps must be an integer >= 1",
    ),
    (
        "mpc tolerance negative",
        DUBINS,
        lambda s: sub(s, "goal_tolerance = 2.0", "goal_tolerance = -2.0"),
        "goal_tolerance must be",
    ),
    # Strings where numbers belong; sizes past what the planner can hold.
    (
        "qpos a string",
        DI,
        lambda s: sub(s, "qpos = [2.5]", 'qpos = ["2.5"]'),
        "start.qpos must be a list of 1 numbers",
    ),
    (
        "qpos a boolean",
        DI,
        lambda s: sub(s, "qpos = [2.5]", "qpos = [true]"),
        "start.qpos must be a list of 1 numbers",
    ),
    (
        "seed above 32 bits",
        DI,
        lambda s: sub(s, "seed = 0", "seed = 4294967296"),
        "seed = 4294967296 is too large: at most 4294967295",
    ),
    (
        "iterations above int32",
        DI,
        lambda s: sub(s, "iterations = 2000", "iterations = 4294967296"),
        "iterations = 4294967296 is too large",
    ),
    (
        "horizon above int32",
        DI,
        lambda s: sub(s, "horizon = 10", "horizon = 4294967296"),
        "horizon = 4294967296 control steps is too large",
    ),
    (
        "horizon beyond memory",
        DI,
        lambda s: sub(s, "horizon = 10", "horizon = 2147483647"),
        "one trajectory (2147483648 states",
    ),
    (
        "mpc max_steps above int32",
        DUBINS,
        lambda s: sub(s, "max_steps = 50", "max_steps = 4294967296"),
        "max_steps = 4294967296 is too large",
    ),
    (
        "start inside a pillar",
        DUBINS,
        lambda s: sub(s, "qpos = [0.0, 0.0, 1.5707963267948966]", "qpos = [0.9, 2.5, 0.0]"),
        "the start state is infeasible: robot geom 'car_geom' is -0.6 from obstacle "
        "'pillar_spine_0' (inside it",
    ),
]

MJCF_CASES = [
    ("broken XML", "<mujoco><worldbody>", "MuJoCo rejected the MJCF"),
    ("not MJCF", "<html><body>hello</body></html>", "MuJoCo rejected the MJCF"),
    ("empty file", "", "MuJoCo rejected the MJCF"),
    (
        "unknown attribute",
        '<mujoco><worldbody><body><joint type="slide" springy="1"/><geom '
        'size=".1"/></body></worldbody></mujoco>',
        "springy",
    ),
    (
        "no actuators",
        '<mujoco><worldbody><body><joint type="slide"/><geom '
        'size=".1"/></body></worldbody></mujoco>',
        "no actuators",
    ),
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


@pytest.mark.parametrize("name, base, edit, expected", TASK_CASES, ids=[c[0] for c in TASK_CASES])
def test_malformed_task_file(name, base, edit, expected, tmp_path, capsys, compile_counter):
    before = len(compile_counter)
    path = materialise(tmp_path, edit(base))
    with pytest.raises(
        ConfigError
    ) as info:  # the task's sections, then the [planner] and [mpc] tables
        load_task(path)
        load_settings(path)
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
    (
        "samples zero",
        ["plan", "double_integrator", "--samples", "0"],
        "num_samples must be an integer >= 2",
    ),
    (
        "temperature nan",
        ["plan", "double_integrator", "--temperature", "nan"],
        "temperature must be",
    ),
    (
        "eta negative",
        ["plan", "double_integrator", "--step-size", "fixed", "--eta", "-1"],
        "eta must be",
    ),
    ("iterations zero", ["plan", "double_integrator", "--iterations", "0"], "iterations must be"),
    ("unknown task", ["plan", "no_such_scene"], "unknown task 'no_such_scene'"),
    (
        "record in missing dir",
        ["plan", "double_integrator", "--record", "/no/such/dir/x.rrd"],
        "does not exist",
    ),
    ("record read-only", ["plan", "double_integrator", "--record", "/proc/x.rrd"], "not writable"),
    ("record is a directory", ["plan", "double_integrator", "--record", "/tmp"], "is a directory"),
    ("mpc max steps zero", ["mpc", "dubins_car", "--max-steps", "0"], "max_steps must be"),
    (
        "mpc tolerance negative",
        ["mpc", "dubins_car", "--goal-tolerance", "-1"],
        "goal_tolerance must be",
    ),
    (
        "logged samples negative",
        ["mpc", "dubins_car", "--max-logged-samples", "-1"],
        "--max-logged-samples must be >= 0",
    ),
    (
        "horizon zero",
        ["plan", "double_integrator", "--horizon", "0"],
        "--horizon must be an integer >= 1",
    ),
    (
        "initial ctrl not numbers",
        ["plan", "double_integrator", "--initial-ctrl", "up"],
        "--initial-ctrl must be 1 comma-separated number (one per",
    ),
    (
        "initial ctrl wrong count",
        ["mpc", "dubins_car", "--initial-ctrl", "0,0"],
        "--initial-ctrl must be 1 finite number (one per",
    ),
    (
        "initial ctrl outside the box",
        ["plan", "double_integrator", "--initial-ctrl", "-2"],
        'use controls = "clip"',
    ),
    (
        "knots beyond the horizon",
        ["plan", "double_integrator", "--knots", "11"],
        "knots (11) cannot exceed the horizon T = 10",
    ),
    ("knots zero", ["plan", "double_integrator", "--knots", "0"], "knots must be an integer >= 1"),
    (
        "spline without knots",
        ["plan", "double_integrator", "--spline", "cubic"],
        "spline='cubic' needs knots",
    ),
    (
        "control period zero",
        ["mpc", "dubins_car", "--control-period", "0"],
        "--control-period must be an integer >= 1",
    ),
    (
        "warp with sharding",
        ["plan", "dubins_car", "--backend", "warp", "--shard-samples"],
        "not supported with backend='warp'",
    ),
]


@pytest.mark.parametrize("name, argv, expected", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_malformed_command_line(name, argv, expected, tmp_path, capsys, compile_counter):
    before = len(compile_counter)
    check_cli(argv, expected, capsys, tmp_path / "out.json")
    assert len(compile_counter) == before


def _loop(t: Path) -> Path:
    (t / "loop.toml").symlink_to(t / "loop.toml")
    return t / "loop.toml"


def _fifo(t: Path) -> Path:
    os.mkfifo(t / "task.toml")
    return t / "task.toml"


def _folder(t: Path) -> Path:
    (t / "tasks.toml").mkdir()
    (t / "tasks.toml" / "a.toml").touch()
    return t / "tasks.toml"


# A task path that is not a readable regular file: (name, path from tmp_path, fragment). Decided
# by os.stat, never by opening it (a FIFO would block the run).
TASK_PATH_CASES = [
    ("a name too long", lambda t: t / ("a" * 300 + ".toml"), "is too long (a name of 305 bytes"),
    ("a bare name too long", lambda t: Path("b" * 300), "is too long (a name of 300 bytes"),
    (
        "a directory",
        _folder,
        "is a directory, not a task file; pass the .toml file in it (it holds a",
    ),
    ("a symbolic link loop", _loop, "is a symbolic link loop, not a regular file"),
    ("a FIFO", _fifo, "is a FIFO (named pipe), not a regular file"),
    ("a character device", lambda t: Path("/dev/zero"), "is a character device"),
    ("a missing file", lambda t: t / "none.toml", "does not exist"),
]


@pytest.mark.parametrize(
    "name, make, expected", TASK_PATH_CASES, ids=[c[0] for c in TASK_PATH_CASES]
)
def test_a_task_path_that_is_not_a_file_is_named_for_what_it_is(
    name, make, expected, tmp_path, capsys, compile_counter
):
    path = make(tmp_path)
    with pytest.raises(ConfigError, match=re.escape(expected)):
        load_task(path)
    check_cli(["plan", str(path)], expected, capsys, tmp_path / "out.json")
    assert not compile_counter


def test_a_folder_named_like_a_bundled_task_does_not_shadow_it(tmp_path, monkeypatch):
    from mjx_mppi.tasks._file import resolve_task_path

    monkeypatch.chdir(tmp_path)
    (tmp_path / "double_integrator").mkdir()
    assert resolve_task_path("double_integrator") == models_dir() / "double_integrator.toml"
    (tmp_path / "dubins_car").write_text(DI)  # a regular file of the name is the user's
    assert resolve_task_path("dubins_car") == Path("dubins_car")


PARSER_CASES = [
    ("an option before the command", ["--bogus"], "unrecognized option --bogus: options go after"),
    ("no command", [], "the following arguments are required: command; see `mjx-mppi --help`"),
    ("an unknown command", ["frob"], "invalid choice: 'frob'"),
    (
        "an unknown plan option",
        ["plan", "double_integrator", "--goal", "1"],
        "unrecognized arguments: --goal 1; see `mjx-mppi plan --help`",
    ),
    (
        "a word for a count",
        ["mpc", "dubins_car", "--samples", "x"],
        "argument --samples: invalid int value: 'x'; see `mjx-mppi mpc --help`",
    ),
    ("no task", ["plan"], "the following arguments are required: TASK"),
]


@pytest.mark.parametrize("name, argv, expected", PARSER_CASES, ids=[c[0] for c in PARSER_CASES])
def test_a_command_line_the_parser_refuses_is_one_line(name, argv, expected, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and expected in err, err


def _zero_sigma_in_a_real_process(out, run):
    import sys

    return run(
        [
            sys.executable,
            "-m",
            "mjx_mppi.cli",
            "plan",
            "double_integrator",
            "--sigma",
            "0",
            "--json",
            str(out / "x.json"),
        ],
        text=True,
        timeout=600,
    )


@pytest.mark.e2e
@pytest.mark.job.with_args(_zero_sigma_in_a_real_process)
def test_cli_exit_status_in_a_real_process(job):
    result, tmp_path = job
    out = tmp_path / "x.json"
    assert result.returncode == 2 and not out.exists()
    assert re.fullmatch(
        r"mjx-mppi: error: sigma must be [^\n]+\n", result.stderr.split("warp\n")[-1]
    )


# Values that would underflow, overflow or exhaust memory inside JAX if they passed
# validation. (name, argv, fragments of the one line: the field, the fix)
OUT_OF_RANGE_CLI_CASES = [
    (
        "seed 2^70",
        ["plan", "double_integrator", "--seed", str(2**70)],
        ["seed = 1180591620717411303424 is too large", "at most 4294967295"],
    ),
    (
        "temperature underflows",
        ["plan", "double_integrator", "--temperature", "1e-50"],
        ["temperature = 1e-50 underflows to 0 in float32", "use a value in [1.18e-38, 3.4e+38]"],
    ),
    (
        "temperature overflows",
        ["plan", "double_integrator", "--temperature", "1e300"],
        ["temperature = 1e+300 overflows to inf in float32"],
    ),
    (
        "sigma underflows",
        ["plan", "double_integrator", "--sigma", "1e-50"],
        ["sigma = 1e-50: sigma^2 underflows", "[1.08e-19, 1.84e+19]"],
    ),
    (
        "sigma overflows",
        ["plan", "double_integrator", "--sigma", "1e20"],
        ["sigma = 1e+20: sigma^2 overflows"],
    ),
    (
        "eta underflows",
        ["plan", "double_integrator", "--step-size", "fixed", "--eta", "1e-50"],
        ["eta = 1e-50 underflows"],
    ),
    (
        "tolerance underflows",
        ["plan", "double_integrator", "--tolerance", "1e-50"],
        ["tolerance = 1e-50 underflows", "(or 0)"],
    ),
    (
        "samples above int32",
        ["plan", "double_integrator", "--samples", str(2**32)],
        ["num_samples = 4294967296 is too large"],
    ),
    (
        "samples beyond memory",
        ["plan", "double_integrator", "--samples", "100000000"],
        [
            "num_samples = 100000000 rollouts of 10 steps needs about",
            "8 GiB is available on the host",
            "lower num_samples",
        ],
    ),
    (
        "horizon 2^40",
        ["plan", "double_integrator", "--horizon", str(2**40)],
        ["--horizon = 1099511627776 is too large"],
    ),
    (
        "lipschitz Hessian beyond memory",
        ["plan", "double_integrator", "--horizon", "1000"],
        [
            "step_size='lipschitz' (the cost Hessian by 4 m^2 = 4000000 rollouts",
            "use step_size 'adaptive'",
        ],
    ),
    (
        "mpc iterations beyond memory",
        ["mpc", "dubins_car", "--iterations", "100000000"],
        ["100000000 iterations in one program", "lower iterations"],
    ),
    (
        "mpc max steps beyond memory",
        ["mpc", "dubins_car", "--max-steps", "100000000"],
        ["an episode of max_steps = 100000000 MPC steps", "lower max_steps"],
    ),
    (
        "mjx plant max steps beyond memory",
        ["mpc", "dubins_car", "--plant", "mjx", "--max-steps", "100000000"],
        ["an episode of max_steps = 100000000 MPC steps", "lower max_steps"],
    ),
]


def _files(folder: Path) -> dict[str, str]:
    import hashlib

    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in folder.rglob("*")
        if p.is_file()
    }


@pytest.mark.parametrize(
    "name, argv, fragments", OUT_OF_RANGE_CLI_CASES, ids=[c[0] for c in OUT_OF_RANGE_CLI_CASES]
)
def test_an_out_of_range_or_inconsistent_option_exits_2_with_one_line(
    name, argv, fragments, tmp_path, capfd, monkeypatch, compile_counter
):
    """Exit 2, one line on stderr naming the field and the fix, no traceback, no compilation,
    and every file in the working directory as it was (checksums), with --json and --record
    pointing at files that existed before."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("the user's notes")
    # A summary of ours (its schema key), which --json may replace: the input's fault is reported.
    (tmp_path / "old.json").write_text(
        '{"schema": "mjx_mppi.summary/1", "task": "an earlier summary"}'
    )
    before = _files(tmp_path)
    assert main(argv + ["--json", "old.json", "--record", "new.rrd", "--quiet"]) == 2
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert (
        out == ""
        and len(lines) == 1
        and lines[0].startswith("mjx-mppi: error:")
        and "Traceback" not in err
    ), err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert _files(tmp_path) == before and len(compile_counter) == 0


# The same faults through the Python API: (name, call, fragments); each raises one ConfigError
# line before anything compiles. A call takes the bundled tasks and three planners built
# beforehand (`p`: "di", "dubins" with N = 8, K = 1, and "dubins_K" with K = 10^8).
def _planner(task, **config):
    from mjx_mppi import Planner, Settings

    return Planner(
        task,
        Settings().replace(**{"num_samples": 8, "iterations": 1, "step_size": "mppi", **config}),
    )


FREE_JOINT_XML = """<mujoco><worldbody><body name="box"><freejoint name="root"/>
      <geom size=".1" mass="1"/></body>
  <body name="cart" pos="1 0 0"><joint name="x" type="slide"/><geom size=".1" mass="1"/></body>
  </worldbody>
  <actuator><motor joint="x" ctrlrange="-1 1"/></actuator></mujoco>"""


def _make(cost=None, horizon=3):
    from mjx_mppi import make_task

    return make_task(models_dir() / "double_integrator.xml", horizon=horizon, cost=cost)


OUT_OF_RANGE_API_CASES = [
    (
        "seed above 32 bits",
        lambda di, dub, p: _planner(di, seed=2**40),
        ["seed = 1099511627776 is too large"],
    ),
    (
        "init seed above 32 bits",
        lambda di, dub, p: p["di"].init(seed=2**70),
        ["seed = 1180591620717411303424"],
    ),
    (
        "temperature underflows",
        lambda di, dub, p: _planner(di, temperature=1e-50),
        ["temperature = 1e-50 underflows to 0 in float32"],
    ),
    (
        "one sigma underflows",
        lambda di, dub, p: _planner(di, sigma=[[0.1]] * 9 + [[1e-30]]),
        ["sigma = 1e-30: sigma^2 underflows"],
    ),
    (
        "adaptive bound overflows",
        lambda di, dub, p: _planner(di, step_size="adaptive", adaptive_max_step=1e39),
        ["adaptive_max_step = 1e+39"],
    ),
    (
        "samples beyond memory",
        lambda di, dub, p: _planner(di, num_samples=10**8),
        ["num_samples = 100000000 rollouts"],
    ),
    (
        "lipschitz Hessian beyond memory",
        lambda di, dub, p: _planner(
            load_task("double_integrator", horizon=1000), step_size="lipschitz"
        ),
        ["step_size='lipschitz'", "4000000 rollouts"],
    ),
    ("plan of K beyond memory", lambda di, dub, p: p["dubins_K"].plan(), ["100000000 iterations"]),
    (
        "mpc of max_steps beyond memory",
        lambda di, dub, p: __import__("mjx_mppi").run_mpc(
            p["dubins"], __import__("mjx_mppi").MpcConfig(max_steps=10**8)
        ),
        ["max_steps = 100000000"],
    ),
    (
        "rollout from a qpos0 of the wrong length",
        lambda di, dub, p: p["di"].rollout(np.zeros((2, 10, 1)), qpos0=[0.0, 1.0]),
        ["qpos0 must be a finite vector of 1 numbers, got shape (2,)"],
    ),
    (
        "rollout of (T, nu) controls",
        lambda di, dub, p: p["di"].rollout(np.zeros((10, 1))),
        ["controls must be a real (N, 10, 1) array"],
    ),
    (
        "init from a qpos0 of the wrong length",
        lambda di, dub, p: p["dubins"].init(qpos0=[0.0]),
        ["qpos0 must be a finite vector of 3"],
    ),
    (
        "cost of the wrong shape",
        lambda di, dub, p: _make(lambda t: t.qpos[:, 0]),
        ["the cost must return a real scalar per sample", "got shape (4,) float32", "jnp.sum"],
    ),
    (
        "complex cost",
        lambda di, dub, p: _make(lambda t: t.qpos.sum() * 1j),
        ["the cost must return a real scalar per sample", "complex64"],
    ),
    (
        "boolean cost",
        lambda di, dub, p: _make(lambda t, params: t.qpos.sum() > 0),
        ["got shape () bool"],
    ),
    (
        "cost returning a tuple",
        lambda di, dub, p: _make(lambda t: (t.qpos.sum(), 0.0)),
        ["got a tuple"],
    ),
    (
        "cost reading an untraced site",
        lambda di, dub, p: _make(lambda t: t.site_xpos["tip"].sum()),
        ["the cost failed when traced", "KeyError: 'tip'", "trace="],
    ),
    (
        "zero start quaternion",
        lambda di, dub, p: __import__("mjx_mppi").make_task(
            __import__("mujoco").MjModel.from_xml_string(FREE_JOINT_XML),
            horizon=3,
            qpos0=[0, 0, 1, 0, 0, 0, 0, 0],
        ),
        [
            "start.qpos[3:7] = [0.0, 0.0, 0.0, 0.0] is the orientation quaternion",
            "free joint 'root'",
            "[1, 0, 0, 0]",
        ],
    ),
    (
        "start inside a pillar",
        lambda di, dub, p: __import__("mjx_mppi").make_task(
            models_dir() / "dubins_car.xml",
            horizon=3,
            body="car",
            qpos0=[0.9, 2.5, 0.0],
            obstacle_prefixes=["pillar_"],
            fixed_controls={"forward": 4.0, "lateral": 0.0},
        ),
        ["the start state is infeasible", "pillar_spine_0"],
    ),
    (
        "horizon beyond memory",
        lambda di, dub, p: _make(horizon=2**31 - 1),
        ["horizon = 2147483647: one trajectory"],
    ),
]


@pytest.mark.parametrize(
    "name, call, fragments", OUT_OF_RANGE_API_CASES, ids=[c[0] for c in OUT_OF_RANGE_API_CASES]
)
def test_an_out_of_range_python_argument_raises_one_config_error(
    name, call, fragments, di_task, compile_counter
):
    dubins = load_task("dubins_car")
    planners = {
        "di": _planner(di_task),
        "dubins": _planner(dubins),
        "dubins_K": _planner(dubins, iterations=10**8),
    }
    before = len(compile_counter)
    with pytest.raises(ConfigError) as info:
        call(di_task, dubins, planners)
    message = str(info.value)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    assert len(compile_counter) == before, "refused only after compiling"
