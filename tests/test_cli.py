"""The mjx-mppi command: a small plan with a recording, and bad input exiting with status 2."""

import json
import sys

import pytest

from conftest import FAST_COMPILE_XLA_FLAGS
from mjx_mppi.cli._main import main

TINY_RUN_XLA_FLAGS = f"--xla_backend_optimization_level=0 {FAST_COMPILE_XLA_FLAGS}"


@pytest.mark.e2e
def test_plan_writes_summary_and_a_recording_read_back_by_rerun(tmp_path, capsys):
    from mjx_mppi.recording import read_properties, read_summary

    rrd, summary = tmp_path / "run.rrd", tmp_path / "run.json"
    argv = ["plan", "double_integrator", "--samples", "64", "--iterations", "3", "--sigma", "0.3"]
    argv += ["--record", str(rrd), "--max-logged-samples", "8", "--json", str(summary), "--quiet"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "plan applied    the mean (plan_choice = mean)" in out and "QP optimum" in out
    assert "mean cost" in out and "best sample" in out and "local L_hat" in out
    data = json.loads(summary.read_text())
    assert data["iterations"] == 3 and data["feasible"] and data["optimality_gap"] >= -1e-6
    # The plan applied is the mean, and both candidates are reported with their gaps.
    assert data["applied"] == "mean" and data["final_cost"] == data["mean_cost"]
    assert (
        data["optimality_gap"]
        == data["mean_gap"]
        == pytest.approx(data["mean_cost"] - data["qp_optimum"])
    )
    assert data["best_sample_gap"] == pytest.approx(data["best_sample_cost"] - data["qp_optimum"])
    recording = read_summary(rrd)
    assert recording.iterations == (0, 1, 2)
    assert {
        "plan/samples/feasible",
        "plan/mean",
        "weights/histogram",
        "diagnostics/free_energy",
    } <= recording.entity_paths
    assert any(path.startswith("scene/") for path in recording.entity_paths)
    # The recording's properties are the summary's configuration, versions and device.
    properties = read_properties(rrd)
    assert {k: properties[k] for k in ("config", "versions", "device")} == {
        k: data[k] for k in ("config", "versions", "device")
    }


@pytest.mark.parametrize(
    "argv, message",
    [
        (["plan", "no_such_task"], "unknown task 'no_such_task'"),
        (["plan", "double_integrator", "--record", "/no/such/dir/run.rrd"], "does not exist"),
        (["plan", "double_integrator", "--json", "/proc/x.json"], "not writable"),
        (["plan", "double_integrator", "--samples", "7"], "num_samples must be even"),
        (["plan", "double_integrator", "--sigma", "-1"], "sigma must be"),
        (
            ["plan", "double_integrator", "--max-logged-samples", "-3"],
            "--max-logged-samples must be >= 0",
        ),
        (["plan", "double_integrator", "--record-every", "0"], "--record-every must be >= 1"),
        (
            ["plan", "double_integrator", "--connect", "http://localhost:9876"],
            "expected a viewer URL",
        ),
        # The task file's step_size is "lipschitz", which CEM does not take.
        (["plan", "double_integrator", "--algorithm", "cem"], "does not apply to algorithm='cem'"),
        (
            [
                "plan",
                "double_integrator",
                "--algorithm",
                "cov-adapt",
                "--step-size",
                "mppi",
                "--sigma",
                "0.3",
                "--sigma-min",
                "0.5",
            ],
            "sigma_min <= sigma <= sigma_max",
        ),
        (["plan", "double_integrator", "--sigma-max", "2"], "sigma_max applies to algorithm"),
    ],
)
def test_bad_input_exits_2_with_one_line_before_compiling(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mjx-mppi: error:") and message in err and "\n" not in err


def _import_the_planner(out, run):
    return run(
        [
            sys.executable,
            "-c",
            "import sys, mjx_mppi, mjx_mppi.core._planner, mjx_mppi.cli; assert 'rerun' not in "
            "sys.modules",
        ],
        text=True,
    )


@pytest.mark.e2e
@pytest.mark.job.with_args(_import_the_planner)
def test_importing_the_planner_does_not_import_rerun(job):
    result, _ = job
    assert result.returncode == 0, result.stderr[-2000:]


# warp-lang made absent in a process that has it (the venv's [warp] extra): the import fails as
# it does where the package is not installed.
WITHOUT_WARP = """
import importlib.abc, sys
class Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] == "warp":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Absent())
"""


def _plan_help(out, run):
    return run([sys.executable, "-m", "mjx_mppi.cli", "plan", "--help"], text=True)


@pytest.mark.e2e
@pytest.mark.job.with_args(_plan_help)
def test_help_lists_options_with_defaults(job):
    result, _ = job
    assert result.returncode == 0
    for option in (
        "--samples",
        "--iterations",
        "--temperature",
        "--sigma",
        "--step-size",
        "--tolerance",
        "--seed",
        "--plan-choice",
        "--record",
        "--connect",
        "--record-every",
        "--max-logged-samples",
        "--quiet",
        "--family {gaussian,log-mppi}",
        "--horizon T",
        "--controls {reject,clip}",
        "--initial-ctrl U1,U2,...",
        "--algorithm {mppi,cov-adapt,cem,predictive}",
        "--elite-fraction F",
        "--smoothing A",
        "--sigma-min",
        "--sigma-max",
        "--knots K",
        "--spline {zero,linear,cubic}",
        "--control-period P",
        "--deadline-ms MS",
    ):
        assert option in result.stdout
    assert "default: 64" in result.stdout
    # Every option but --help states its default.
    # An option starts its line at two spaces (a wrapped help line that begins with "--" does not).
    options = [
        line
        for line in result.stdout.splitlines()
        if line.startswith("  --") and "--help" not in line
    ]
    assert result.stdout.count("(default:") == len(options) == 32


def _build_the_wheel(out, run):
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    return run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(repo)],
        text=True,
        timeout=600,
    )


@pytest.mark.e2e
@pytest.mark.job.with_args(_build_the_wheel)
def test_the_wheel_installs_the_bundled_models_with_the_package(job):
    """`pip install .` must carry models/ along, so bundled tasks load outside the repository."""
    import zipfile

    result, tmp_path = job
    assert result.returncode == 0, result.stderr[-2000:]
    (wheel,) = tmp_path.glob("mjx_mppi-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in ("double_integrator", "dubins_car"):
        assert f"mjx_mppi/models/{model}.xml" in names and f"mjx_mppi/models/{model}.toml" in names
    assert any(name.endswith("entry_points.txt") for name in names)


def _cli_process(run, tmp_path, env_changes, *args, without_warp=False):
    """A tiny ``mjx-mppi plan double_integrator`` in a process of its own; ``without_warp``
    makes warp-lang absent in it (``WITHOUT_WARP``)."""
    out = tmp_path / "summary.json"
    out.unlink(missing_ok=True)
    entry = (
        [
            "-c",
            WITHOUT_WARP + "import runpy; sys.argv[0] = 'mjx-mppi'; "
            "runpy.run_module('mjx_mppi.cli', run_name='__main__')",
        ]
        if without_warp
        else ["-m", "mjx_mppi.cli"]
    )
    result = run(
        # The double integrator: the device count does not depend on the task, and it compiles
        # fastest (the step size neither: eta = 1 skips the Lipschitz rule's Hessian program);
        # a tiny run, so XLA's level-0 code generation as in this process.
        [
            sys.executable,
            *entry,
            "plan",
            "double_integrator",
            "--iterations",
            "2",
            "--samples",
            "64",
            "--sigma",
            "0.3",
            "--step-size",
            "mppi",
            "--quiet",
            "--json",
            str(out),
            *args,
        ],
        env_changes={"XLA_FLAGS": TINY_RUN_XLA_FLAGS, "JAX_PLATFORMS": "cpu", **env_changes},
        text=True,
        timeout=600,
    )
    return result, (json.loads(out.read_text()) if out.exists() else None)


def _four_device_settings(out, run):
    return [
        _cli_process(run, out, {}),
        _cli_process(run, out, {"MJX_MPPI_CPU_DEVICES": "4"}, "--no-shard-samples"),
        # An explicit XLA_FLAGS wins over the default; this one runs with warp-lang absent.
        _cli_process(
            run,
            out,
            {"XLA_FLAGS": f"{TINY_RUN_XLA_FLAGS} --xla_force_host_platform_device_count=1"},
            without_warp=True,
        ),
        _cli_process(run, out, {"MJX_MPPI_CPU_DEVICES": "two"}),
    ]


@pytest.mark.e2e
@pytest.mark.job.with_args(_four_device_settings)
def test_the_command_uses_every_cpu_core_unless_told_otherwise(job):
    import os

    cores = len(os.sched_getaffinity(0))
    (default, four, explicit, bad), _ = job
    result, summary = default
    assert result.returncode == 0, result.stderr[-2000:]
    assert summary["backend"] == "cpu" and summary["devices"] == cores
    assert summary["shard_samples"] is (cores > 1 and 64 % cores == 0)
    result, summary = four
    assert (
        result.returncode == 0 and summary["devices"] == 4 and summary["shard_samples"] is False
    ), result.stderr[-2000:]
    # An explicit XLA_FLAGS wins over the default.
    result, summary = explicit
    assert (
        result.returncode == 0 and summary["devices"] == 1 and summary["shard_samples"] is False
    ), result.stderr[-2000:]
    result, summary = bad
    assert result.returncode == 2 and summary is None
    assert "MJX_MPPI_CPU_DEVICES must be a whole number" in result.stderr


@pytest.mark.e2e
@pytest.mark.job.with_args(_four_device_settings)
def test_without_warp_stdout_holds_the_summary_alone(job):
    """mujoco.mjx prints two "Failed to import warp" lines on stdout where warp-lang is absent:
    the command's stdout is its summary, and stderr has none of them either."""
    (_, _, (result, summary), _), _ = job
    assert result.returncode == 0 and summary is not None, result.stderr[-2000:]
    lines = result.stdout.splitlines()
    assert "Failed to import" not in result.stdout + result.stderr, result.stdout
    assert lines and lines[0].startswith("task "), lines[:3]


def test_json_summaries_are_strict_json(tmp_path):
    """inf (no feasible sample) and NaN (a diagnostic not computed) are written as null, so a
    strict JSON reader (parse_constant raising on Infinity/NaN) reads the file."""
    from mjx_mppi.cli._summary import write_json

    path = tmp_path / "s.json"
    write_json(
        path,
        {
            "best_sample_cost": float("inf"),
            "lipschitz_local": float("nan"),
            "costs": [1.5, float("-inf")],
        },
    )

    def refuse(constant):
        raise ValueError(f"non-strict JSON constant {constant}")

    assert json.loads(path.read_text(), parse_constant=refuse) == {
        "schema": "mjx_mppi.summary/1",
        "best_sample_cost": None,
        "lipschitz_local": None,
        "costs": [1.5, None],
    }


@pytest.mark.e2e
def test_horizon_and_family_options_rebuild_the_task_and_the_family(tmp_path, di_task):
    """--horizon 4 plans 4 steps; --family log-mppi plans exactly what Python's Log-MPPI planner
    of the same settings plans (the family ``Settings().replace(family="log-mppi")`` names; a
    Gaussian's samples differ, so a family ignored would fail)."""
    import numpy as np

    from mjx_mppi import Planner, load_settings, load_task
    from mjx_mppi.core import LogNormalMixtureFamily
    from mjx_mppi.core._families import LOG_MPPI_SIGMA_LN

    out = tmp_path / "plan.json"
    argv = [
        "plan",
        "double_integrator",
        "--samples",
        "16",
        "--iterations",
        "3",
        "--sigma",
        "0.3",
        "--step-size",
        "mppi",
        "--quiet",
        "--json",
        str(out),
    ]
    assert main(argv + ["--horizon", "4", "--family", "log-mppi"]) == 0
    summary = json.loads(out.read_text())
    assert (
        summary["horizon"] == 4
        and len(summary["controls"]) == 4
        and summary["family"] == "log-mppi"
    )
    task = load_task("double_integrator", horizon=4)
    config = load_settings(task.source, num_samples=16, iterations=3, sigma=0.3, step_size="mppi")
    family = LogNormalMixtureFamily.with_variance(0.3, LOG_MPPI_SIGMA_LN, 4, 1)
    planner = Planner(task, config, family=family)
    # The command line's own sequence (K = 3 iterations in one chunk, then the plan choice):
    # the same programs, which the session's compilation cache holds from the run above.
    ((state, diagnostics),) = planner.run_chunks(planner.init())
    expected = planner.result(
        planner.summarize(state, diagnostics, len(diagnostics.free_energy)), state
    )
    assert expected.iterations == 3 and expected.source == "mean"
    np.testing.assert_allclose(summary["controls"], expected.controls, rtol=1e-5, atol=1e-7)


@pytest.mark.e2e
def test_algorithm_option_plans_what_the_python_planner_of_that_rule_plans(tmp_path):
    """--algorithm cov-adapt --sigma-min/--sigma-max reach the planner: the command's plan equals
    Python's cov-adapt planner of the same settings (a Gaussian with fixed sigma moves differently
    after the first update, so an option ignored would fail), the JSON names the rule and the
    recording holds every iteration's diagnostics and weights."""
    import numpy as np

    from mjx_mppi import Planner, load_settings, load_task
    from mjx_mppi.recording import read_summary

    out, rrd = tmp_path / "plan.json", tmp_path / "plan.rrd"
    argv = [
        "plan",
        "double_integrator",
        "--samples",
        "16",
        "--iterations",
        "3",
        "--sigma",
        "0.3",
        "--step-size",
        "mppi",
        "--algorithm",
        "cov-adapt",
        "--sigma-min",
        "0.05",
        "--sigma-max",
        "0.6",
        "--quiet",
        "--json",
        str(out),
        "--record",
        str(rrd),
        "--max-logged-samples",
        "4",
    ]
    assert main(argv) == 0
    recording = read_summary(rrd)
    assert recording.iterations == (0, 1, 2)
    assert {
        "weights/histogram",
        "diagnostics/free_energy",
        "diagnostics/ess",
    } <= recording.entity_paths
    summary = json.loads(out.read_text())
    assert summary["algorithm"] == "cov-adapt" and summary["final_sigma"] != pytest.approx(0.3)
    task = load_task("double_integrator")
    config = load_settings(
        task.source,
        num_samples=16,
        iterations=3,
        sigma=0.3,
        step_size="mppi",
        algorithm="cov-adapt",
        sigma_min=0.05,
        sigma_max=0.6,
    )
    expected = Planner(task, config).plan()
    np.testing.assert_allclose(summary["controls"], expected.controls, rtol=1e-5, atol=1e-7)
    fixed = Planner(
        task, load_settings(task.source, num_samples=16, iterations=3, sigma=0.3, step_size="mppi")
    ).plan()
    assert np.abs(fixed.controls - expected.controls).max() > 1e-3


def _mjx_plant_on_two_cpu_devices(out, run):
    """``mpc --plant mjx`` with the command line's defaults on 2 XLA CPU devices (the samples
    sharded across them), and the same episode unsharded."""
    from conftest import POINT_MASS_TOML, POINT_MASS_XML

    (out / "point_mass.xml").write_text(POINT_MASS_XML)
    (out / "task.toml").write_text(POINT_MASS_TOML)
    results = []
    for extra in ([], ["--no-shard-samples"]):
        json_path = out / f"mpc{len(results)}.json"
        result = run(
            [
                sys.executable,
                "-m",
                "mjx_mppi.cli",
                "mpc",
                str(out / "task.toml"),
                "--plant",
                "mjx",
                "--quiet",
                "--controls",
                "clip",
                "--sigma",
                "0.3",
                "--json",
                str(json_path),
                *extra,
            ],
            env_changes={
                "XLA_FLAGS": FAST_COMPILE_XLA_FLAGS,
                "JAX_PLATFORMS": "cpu",
                "MJX_MPPI_CPU_DEVICES": "2",
            },
            text=True,
            timeout=600,
        )
        results.append((result, json.loads(json_path.read_text()) if json_path.exists() else None))
    return results


@pytest.mark.e2e
@pytest.mark.job.with_args(_mjx_plant_on_two_cpu_devices)
def test_the_mjx_plant_runs_with_samples_sharded_over_cpu_devices(job):
    """The compiled episode used to mix devices (the planner's state replicated over the sample
    mesh, the plant on device 0) and crash; now the plant is placed as the state is, and the
    sharded episode executes exactly the unsharded one's path."""
    import numpy as np

    ((sharded, a), (single, b)), _ = job
    assert sharded.returncode == 0, sharded.stderr[-3000:]
    assert single.returncode == 0, single.stderr[-3000:]
    assert (
        a["devices"] == b["devices"] == 2
        and a["shard_samples"] is True
        and b["shard_samples"] is False
    )
    assert a["plant"] == "mjx" and a["steps"] == b["steps"] == 3
    np.testing.assert_allclose(a["executed_qpos"], b["executed_qpos"], atol=1e-6)


def _without_times(summary: dict) -> dict:
    """A summary less what a second run differs in by design: times, the recording, and
    whether its traced programs were stored or read."""
    return {
        k: v
        for k, v in summary.items()
        if "time" not in k and k != "recording" and not k.startswith("traced_program")
    }


def test_a_summary_holds_its_configuration_and_rerun_reproduces_it(tmp_path, capsys):
    """The JSON holds the resolved settings (seed, N, tau among them), the stack's versions and
    the device; `mjx-mppi rerun` runs it again to the same JSON apart from the times; a task file
    edited since is refused, as is a file that is not a summary."""
    import shutil

    from mjx_mppi.tasks import models_dir

    for name in ("double_integrator.toml", "double_integrator.xml"):
        shutil.copy(models_dir() / name, tmp_path / name)
    task, first, second = (
        tmp_path / "double_integrator.toml",
        tmp_path / "a.json",
        tmp_path / "b.json",
    )
    argv = ["plan", str(task), "--samples", "16", "--iterations", "3", "--seed", "7"]
    argv += ["--step-size", "mppi", "--quiet"]
    assert main([*argv, "--json", str(first)]) == 0
    summary = json.loads(first.read_text())
    config = summary["config"]
    assert config["planner"]["seed"] == 7 and config["planner"]["num_samples"] == 16
    assert config["planner"]["temperature"] == 1.0 and config["task_settings"]["horizon"] == 10
    assert config["options"] == [*argv[2:-1]]
    assert summary["versions"]["mujoco"] and summary["versions"]["jax"]
    assert summary["device"]["backend"] == "cpu" and summary["device"]["device_count"] >= 1
    assert main(["rerun", str(first), "--json", str(second), "--quiet"]) == 0
    assert _without_times(json.loads(second.read_text())) == _without_times(summary)
    capsys.readouterr()
    task.write_text(task.read_text().replace("horizon = 10", "horizon = 9"))
    assert main(["rerun", str(first), "--json", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err
    assert "the task file of" in err and "changed since the run" in err and err.count("\n") == 1
    (tmp_path / "notes.json").write_text('{"task": 1}')
    assert main(["rerun", str(tmp_path / "notes.json")]) == 2
    assert "not a JSON summary with its configuration" in capsys.readouterr().err
