"""Smoke tests of the benchmark: it runs at tiny sizes and writes valid JSON and markdown.

No timing is asserted (timings depend on the machine and its load); what is checked is that
every baseline computes the same function as the MJX rollout, since a benchmark of a
different function would mean nothing.
"""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))

from benchmarks import cli, levers, planning, tables, targets  # noqa: E402 - after sys.path


@pytest.fixture(scope="module")
def quick_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    argv = [
        "--quick",
        "--sections",
        "rollouts",
        "--json",
        str(out / "bench.json"),
        "--markdown",
        str(out / "BENCHMARKS.md"),
        "--label",
        "smoke",
        "--quiet",
    ]
    assert cli.main(argv) == 0
    return out


@pytest.mark.e2e
def test_quick_run_writes_json_with_every_baseline(quick_results):
    results = json.loads((quick_results / "bench.json").read_text())
    assert results["machine"]["backend"] == "cpu"
    for task in ("dubins_car", "double_integrator"):
        rows = results["rollouts"][task]
        for method in ("mjx", "floor", "native"):
            assert rows[method] and rows[method][0]["sample_steps_per_s"] > 0, (task, method)


@pytest.mark.e2e
def test_floor_and_native_compute_the_mjx_rollout(quick_results):
    results = json.loads((quick_results / "bench.json").read_text())
    for task in ("dubins_car", "double_integrator"):
        agreement = results["rollouts"][task]["agreement"]
        for baseline in ("floor", "native"):
            assert agreement[baseline]["feasibility_agreement"] == 1.0, (task, baseline)
            assert agreement[baseline]["max_relative_cost_difference"] < 1e-4, (task, baseline)


@pytest.mark.e2e
def test_markdown_block_is_replaced_not_duplicated(quick_results, tmp_path):
    text = (quick_results / "BENCHMARKS.md").read_text()
    assert (
        text.count("<!-- bench:smoke:begin -->") == 1 and "Rollout throughput, dubins_car" in text
    )
    path = tmp_path / "B.md"
    path.write_text("# Benchmarks\n\nnotes\n")
    tables.write_markdown_block(path, "x", "first")
    tables.write_markdown_block(path, "x", "second")
    text = path.read_text()
    assert (
        "notes" in text
        and "second" in text
        and "first" not in text
        and text.count("bench:x:begin") == 1
    )


@pytest.mark.e2e
def test_from_json_renders_plot(quick_results, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "scaling.png"
    assert (
        cli.main(["--from-json", str(quick_results / "bench.json"), "--plot", str(png), "--quiet"])
        == 0
    )
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_import_pulls_in_neither_rerun_nor_matplotlib():
    code = (
        f"import sys; sys.path.insert(0, {str(SCRIPTS)!r}); import benchmarks.cli; "
        "print('benchmarks.levers' in sys.modules, 'matplotlib' in sys.modules or 'rerun' in "
        "sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    # The last line is ours (MuJoCo may print "Failed to import warp" lines before it).
    assert out.strip().splitlines()[-1].split() == ["True", "False"]


def test_latency_knee_and_targets_from_known_numbers():
    rows = [
        {"N": n, "median_s": t}
        for n, t in [(256, 1e-3), (1024, 1.1e-3), (4096, 1.5e-3), (16384, 4e-3), (65536, 1.5e-2)]
    ]
    knee = planning.latency_knee(rows)
    assert knee["flat_until_N"] == 4096 and knee["throughput_within_2x_from_N"] == 4096
    results = {
        "machine": {"backend": "gpu"},
        "rollouts": {
            "dubins_car": {
                "mjx": [{"N": 131072, "median_s": 0.01}],
                "floor": [{"N": 131072, "median_s": 0.001}],
            }
        },
        "planner": {
            "dubins_car": [
                {"N": 1024, "K": 10, "iteration": {"median_s": 5e-4}, "plan": {"median_s": 2e-2}}
            ]
        },
    }
    met = {g["target"]: g["met"] for g in targets.targets(results)}
    assert met == {
        "Dubins rollouts at N = 131072 within 5x of the JAX floor": False,
        "one iteration at N = 1024, T = 20 under 1 ms": True,
        "K = 10 plan at 100 Hz (under 10 ms)": False,
    }


@pytest.mark.e2e
def test_entry_script_help_and_unknown_lever():
    script = SCRIPTS / "bench.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--help"], capture_output=True, text=True, check=True
    )
    assert "--quick" in proc.stdout and "--from-json" in proc.stdout
    # The levers that patched JAX or the library are gone: asking for one is an error, not a no-op.
    for lever in ("unroll_scan", "no_curvature_diagnostic", "all"):
        assert lever not in levers.LEVERS
        assert cli.main(["--levers", lever, "--quiet"]) == 2


def test_lean_task_is_a_new_task_and_leaves_the_original_alone():
    import mujoco

    from mjx_mppi import Task, load_task

    task = load_task("dubins_car")
    flags_before = int(task.mj_model.opt.disableflags)
    lean = levers.lean_mjx_task(task)
    assert isinstance(lean, Task) and lean is not task and lean.mj_model is not task.mj_model
    assert int(task.mj_model.opt.disableflags) == flags_before
    assert lean.mj_model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    assert lean.mj_model.opt.iterations == 1
    assert lean.horizon == task.horizon and lean.obstacles is task.obstacles


def _backend_benchmark(out, run):
    if importlib.util.find_spec("warp") is None:  # the test skips
        return None
    argv = [
        "bench_backends.py",
        "--quick",
        "--out",
        str(out),
        "--sections",
        "rollouts",
        "--tasks",
        "double_integrator",
        "--variants",
        "jax,warp/warp,warp/none",
        "--sizes",
        "8",
        "--quiet",
    ]
    code = (
        "import runpy, sys; sys.modules['rerun'] = sys.modules['cvxpy'] = None; sys.argv = "
        f"{argv!r}; "
        f"runpy.run_path({str(SCRIPTS / 'bench_backends.py')!r}, run_name='__main__')"
    )
    return run([sys.executable, "-c", code], text=True, timeout=600)


@pytest.mark.e2e
@pytest.mark.job.with_args(_backend_benchmark)
def test_the_backend_benchmark_runs_without_rerun_or_cvxpy_and_records_what_fails(job):
    """scripts/bench_backends.py at tiny sizes, rerun-sdk and cvxpy made unimportable: the JAX and
    Warp rollouts and the floor are timed and agree, and Warp's CUDA graph capture, which a
    CPU cannot do, is recorded as a failed row instead of ending the run. (A subprocess, run
    as a job job: tests/conftest.py.)"""
    pytest.importorskip("warp", reason="warp-lang is not installed: pip install 'mjx-mppi[warp]'")
    result, tmp_path = job
    assert result.returncode == 0, result.stderr[-2000:]
    data = json.loads((tmp_path / "rollouts.json").read_text())
    rows = data["rollouts"]["double_integrator"]
    assert all(rows[m][0]["median_s"] > 0 for m in ("jax", "warp/none", "floor"))
    assert "not supported for JAX CPU FFI" in rows["warp/warp"][0]["error"]
    assert rows["agreement"]["warp/none"]["feasibility_agreement"] == 1.0
    assert rows["agreement"]["warp/none"]["max_relative_cost_difference"] < 1e-5
    assert "| 8 | " in result.stdout and f"rollouts: {data['machine']['device']}" in result.stdout


def test_the_solver_rule_takes_the_fastest_row_that_keeps_the_physics():
    from benchmarks import solver

    rows = [
        {"label": "as written", "median_s": 3.0, "keeps_physics": True},
        {"label": "fast but different", "median_s": 1.0, "keeps_physics": False},
        {"label": "same and faster", "median_s": 2.0, "keeps_physics": True},
    ]
    assert solver.choose(rows)["label"] == "same and faster"
    assert solver.choose([rows[0] | {"keeps_physics": False}, rows[1]])["label"] == "as written"


def test_c_mujocos_solver_work_is_counted_within_the_models_limits():
    from benchmarks import solver
    from mjx_mppi import load_task

    task = load_task("cartpole_swingup")
    controls = np.full((2, task.horizon, 1), 3.0)  # full force: the cart reaches its rail's end
    work = solver.c_solver_work(task, controls)
    assert (work["limit_iterations"], work["limit_ls_iterations"]) == (100, 50)  # the MJCF's
    assert 1 <= work["iterations_max"] <= 100
    assert 0 < work["iterations_mean"] < work["iterations_max"]  # the limit is hit at some steps
    assert 1 <= work["ls_evaluations_max"] <= 50


def test_against_runs_the_same_options_and_pairs_the_figures_both_measured():
    from benchmarks import against

    argv = ["--sections", "solver", "--against", "HEAD~1", "--json", "a.json", "--markdown=B.md"]
    assert against.child_argv(argv, Path("/t/x.json")) == [
        "--sections",
        "solver",
        "--json",
        "/t/x.json",
        "--quiet",
    ]
    ours = {
        "rollouts": {"dubins": {"mjx": [{"N": 64, "median_s": 0.002}, {"N": 128, "median_s": 1.0}]}}
    }
    theirs = {"rollouts": {"dubins": {"mjx": [{"N": 64, "median_s": 0.004}]}}}
    rows = against.comparison({**ours, "against": {"ref": "HEAD~1", "results": theirs}})
    assert rows == [
        {
            "what": "rollouts / dubins / mjx / N=64",
            "key": "median_s",
            "this": 0.002,
            "ref": 0.004,
            "ratio": 0.5,
        }
    ]
    table = against.comparison_table({**ours, "against": {"ref": "HEAD~1", "results": theirs}})
    assert "| rollouts / dubins / mjx / N=64 | 2.000 ms | 4.000 ms | 0.50 |" in table
    failed = against.run_against("no-such-ref", [], print)
    assert "not a commit" in failed["error"]
