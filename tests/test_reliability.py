"""Reliability: planning faults, a hyperparameter property test, determinism across processes,
a long MPC soak, and interrupted or killed recordings."""

import json
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_mppi import MpcConfig, Planner, Settings, load_settings, make_task, run_mpc
from mjx_mppi.core._families import GaussianFamily
from mjx_mppi.tasks import models_dir

DI_XML = models_dir() / "double_integrator.xml"


def test_samples_with_non_finite_states_are_infeasible_and_controls_stay_finite(tmp_path):
    # A motor gear of 1e37: after 5 unit steps x_5 = 1e37 (4.5 u_0 + 3.5 u_1 + ... + 0.5 u_4),
    # which overflows float32 (3.4e38) when that sum exceeds ~34: with sigma = 5 about a
    # third of the samples go to inf (then NaN), the rest stay finite. log1p keeps the
    # finite samples' costs finite.
    xml = DI_XML.read_text().replace('gear="1" ctrllimited="true" ctrlrange="-1 1"', 'gear="1e37"')
    (tmp_path / "unstable.xml").write_text(xml)
    task = make_task(
        tmp_path / "unstable.xml",
        horizon=5,
        qpos0=[0.0],
        cost=lambda t: jnp.sum(jnp.log1p(jnp.abs(t.qpos))),
    )
    planner = Planner(task, Settings().replace(num_samples=64, iterations=4, sigma=5.0, seed=0))
    result = planner.plan()
    d = result.diagnostics
    assert result.iterations == 4
    # Counted per cause (columns: control bound, state bound, non-finite state, collision, Warp
    # buffer overflow, task constraint): the only cause here is the non-finite state, so it
    # alone accounts for the rejected samples.
    control, state, non_finite, collision, overflow, constraint = d.infeasible_samples.T
    assert np.all(non_finite > 0) and np.all(d.acceptance < 1) and np.all(d.acceptance > 0)
    assert np.isclose(d.acceptance, 1 - non_finite / 64).all()
    assert not (
        control.any() or state.any() or collision.any() or overflow.any() or constraint.any()
    )
    assert np.isfinite(result.controls).all() and result.feasible
    assert not any(
        np.isnan(np.asarray(x)).any() for x in d._replace(lipschitz_estimate=0.0)
    )  # L_hat: not computed


@pytest.mark.e2e
def test_planner_state_stays_finite_under_random_hyperparameters(di_task):
    """1000 seeded draws of tau, sigma, eta and start states, one compiled vmapped update."""
    planner = Planner(
        di_task, Settings().replace(num_samples=16, iterations=1, step_size="fixed", seed=0)
    )
    rng = np.random.default_rng(1234)
    n = 1000
    tau = 10 ** rng.uniform(-3, 3, n)
    sigma = 10 ** rng.uniform(-3, 1, n)
    eta = 10 ** rng.uniform(-3, 1, n)
    qpos0 = rng.uniform(-5, 5, (n, 1))
    qvel0 = rng.uniform(-1, 1, (n, 1))
    means = rng.uniform(-1, 1, (n, 10, 1))
    keys = jax.random.split(jax.random.key(0), n)
    states = jax.vmap(planner.make_state)(means, keys, eta, qpos0, qvel0)
    f32 = jnp.float32
    states = states._replace(
        family=GaussianFamily(
            sigma=jnp.broadcast_to(jnp.asarray(sigma, f32)[:, None, None], (n, 10, 1))
        ),
        hyper=states.hyper._replace(temperature=jnp.asarray(tau, f32)),
    )
    update = jax.jit(jax.vmap(planner.update))
    for _ in range(3):
        states, info = update(states)
        assert np.isfinite(np.asarray(states.theta)).all()
        for name in ("free_energy", "grad_norm", "ess", "acceptance", "step_size", "mean"):
            value = np.asarray(getattr(info, name))
            assert not np.isnan(value).any(), name
        # F_hat is +inf exactly when nothing was feasible (the update is then skipped).
        np.testing.assert_array_equal(
            np.isinf(np.asarray(info.free_energy)), np.asarray(info.acceptance) == 0
        )
    assert 0 < np.mean(np.asarray(info.acceptance) > 0) < 1  # the draws cover both regimes


def _recording_content(path):
    """Every logged row per entity, order-independent. Row ids and Rerun's own recording
    properties (``/__properties``: the wall-clock start time) differ by construction."""
    from rerun.chunk import RrdReader

    content = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        rows = zip(*(batch.column(n).to_pylist() for n in names))
        content.setdefault(chunk.entity_path, []).extend(repr(r) for r in rows)
    return {k: sorted(v) for k, v in content.items()}


def _two_seeded_plans(out, run):
    # Run 0 compiles into the session's compilation cache (the interrupted runs below plan the
    # same program: 64 samples, chunks of 100 iterations, 4 logged samples); run 1 compiles
    # afresh with the cache off, so the compiled program itself must be reproducible too.
    done = []
    for index, env_changes in enumerate(({}, {"MJX_MPPI_COMPILATION_CACHE": "off"})):
        rrd, summary = out / f"run{index}.rrd", out / f"run{index}.json"
        command = [
            sys.executable,
            "-m",
            "mjx_mppi.cli",
            "plan",
            "double_integrator",
            "--samples",
            "64",
            "--iterations",
            "150",
            "--sigma",
            "0.3",
            "--seed",
            "7",
            "--max-logged-samples",
            "4",
            "--record",
            str(rrd),
            "--json",
            str(summary),
            "--quiet",
        ]
        done.append((run(command, env_changes=env_changes, text=True, timeout=600), rrd, summary))
    return done


@pytest.mark.e2e
@pytest.mark.job.with_args(_two_seeded_plans)
def test_same_seed_gives_bitwise_the_same_plan_and_recording_in_separate_processes(job):
    outputs = []
    for result, rrd, summary in job[0]:
        assert result.returncode == 0, result.stderr[-3000:]
        outputs.append((json.loads(summary.read_text()), _recording_content(rrd)))
    (a, rec_a), (b, rec_b) = outputs
    assert a["controls"] == b["controls"] and a["final_cost"] == b["final_cost"]
    assert rec_a.keys() == rec_b.keys() and len(rec_a) > 10
    for entity in rec_a:
        assert rec_a[entity] == rec_b[entity], entity


def _rss_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.e2e
def test_long_mpc_soak_does_not_recompile_or_grow_memory(di_task):
    # sigma = 0.1 keeps sampled velocities (a random walk over 10 steps) inside |v| <= 1.
    planner = Planner(di_task, Settings().replace(num_samples=32, iterations=1, sigma=0.1, seed=0))
    compiles, rss = [], {}
    warm = {"done": False}

    def listener(event, duration, **kwargs):
        if "backend_compile" in event and warm["done"]:
            compiles.append(event)

    def on_step(step, result, info):
        # Counted from the end of the first step to the end of the last one.
        warm["done"] = step < 999
        if step in (100, 999):
            rss[step] = _rss_bytes()

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        episode = run_mpc(planner, MpcConfig(max_steps=1000, goal_tolerance=0.0), on_step=on_step)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert episode.steps == 1000 and episode.reason == "step limit (1000) reached", episode.reason
    assert compiles == [], f"{len(compiles)} compilations after warm-up"
    growth = rss[999] - rss[100]
    print(f"resident memory growth over MPC steps 100..999: {growth / 1e6:.2f} MB")
    assert growth < 20e6
    assert np.isfinite(episode.qpos).all()


def _verify(path, footers=True):
    command = [sys.executable, "-m", "rerun_cli", "rrd", "verify", str(path)]
    if not footers:
        command[-1:-1] = ["--check-footers", "false"]
    return subprocess.run(command, capture_output=True, text=True)


# SIGINT as in a terminal: a pytest started in the job of a non-interactive shell
# ignores SIGINT, and a child that inherits SIG_IGN never raises KeyboardInterrupt. This shim
# restores the default disposition and execs the command (no preexec_fn: the job runs in a
# thread of a multithreaded JAX process, which must not fork Python code).
_DEFAULT_SIGINT = (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])"
)


def _interrupted_run(sig):
    def job(out, run):
        rrd, summary = out / "long.rrd", out / "long.json"
        command = [
            sys.executable,
            "-c",
            _DEFAULT_SIGINT,
            "-m",
            "mjx_mppi.cli",
            "plan",
            "double_integrator",
            "--samples",
            "64",
            "--iterations",
            "100000",
            "--sigma",
            "0.3",
            "--max-logged-samples",
            "4",
            "--record",
            str(rrd),
            "--json",
            str(summary),
            "--quiet",
        ]
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            deadline = time.time() + 120
            while time.time() < deadline:  # wait until a few chunks of iterations are in the file
                time.sleep(1.0)
                if rrd.exists() and rrd.stat().st_size > 400_000:
                    break
            process.send_signal(sig)
            out_text, err_text = process.communicate(timeout=60)
        finally:
            process.kill()
        verified = _verify(rrd, footers=sig == signal.SIGINT)
        return dict(
            returncode=process.returncode,
            out=out_text,
            err=err_text,
            rrd=rrd,
            summary=summary,
            verified=verified,
        )

    job.__name__ = f"interrupted_run_{signal.Signals(sig).name}"
    return job


@pytest.mark.e2e
@pytest.mark.parametrize(
    "sig",
    [
        pytest.param(sig, marks=pytest.mark.job.with_args(_interrupted_run(sig)))
        for sig in (signal.SIGINT, signal.SIGKILL)
    ],
)
def test_interrupted_or_killed_run_leaves_a_verifiable_recording(sig, job):
    from mjx_mppi.recording import read_summary

    done, _ = job
    rrd, summary, result = done["rrd"], done["summary"], done["verified"]
    if sig == signal.SIGINT:
        assert done["returncode"] == 130, done["err"]
        assert "(interrupted)" in done["out"] and json.loads(summary.read_text())["interrupted"]
        assert result.returncode == 0, result.stderr
        iterations = read_summary(rrd).iterations
        assert iterations == tuple(range(len(iterations))) and len(iterations) >= 100
    else:
        assert done["returncode"] == -signal.SIGKILL
        assert result.returncode == 0, result.stderr


# Runs that end with nothing to use say so.

# A 1 kg mass on a slide joint driven through a gear of 1e12 with no control range: a control
# of 0.1 gives a force of 1e11 N, an acceleration above C MuJoCo's 1e10 limit (mjWARN_BADQACC),
# where MuJoCo resets its state to qpos0 = 0. MJX (float32) steps on: the planner's rollouts
# stay finite and feasible (x ~ 1e9), so the plan moves the mean and the C plant diverges.
HUGE_GEAR_XML = """<mujoco><option timestep="0.1"/>
  <worldbody><body name="mass"><joint name="x" type="slide" axis="1 0 0"/>
    <geom size=".1" mass="1" contype="0" conaffinity="0"/></body></worldbody>
  <actuator><motor name="u" joint="x" gear="1e12"/></actuator>
</mujoco>"""
HUGE_GEAR_TOML = """model = "huge_gear.xml"
horizon = 3
body = "mass"
[start]
qpos = [1.0]
[cost]
qpos_weight = [1.0]
[planner]
num_samples = 8
iterations = 1
sigma = 0.5
antithetic = false
step_size = "mppi"
[mpc]
max_steps = 3
goal_tolerance = 0.0
"""


def test_a_diverged_c_plant_ends_the_episode_with_its_own_outcome(tmp_path, capfd, monkeypatch):
    from mjx_mppi import load_task
    from mjx_mppi.cli._main import main

    monkeypatch.chdir(tmp_path)  # MuJoCo's default warning handler would write MUJOCO_LOG.TXT here
    (tmp_path / "huge_gear.xml").write_text(HUGE_GEAR_XML)
    (tmp_path / "task.toml").write_text(HUGE_GEAR_TOML)
    assert main(["mpc", "task.toml", "--quiet", "--json", "out.json"]) == 3
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "mjx-mppi: error: the C MuJoCo plant diverged at MPC step 0: "
    ), err
    assert "mjWARN_BADQACC" in lines[0] and "lower the control range or sigma" in lines[0]
    assert (
        "result          NONE: the C MuJoCo plant diverged" in out
        and "FAILED: the C MuJoCo plant diverged" in out
    )
    summary = json.loads((tmp_path / "out.json").read_text())
    assert (
        summary["plant_diverged"]
        and summary["steps"] == 0
        and summary["no_result"].startswith("the C MuJoCo plant")
    )
    # The executed path ends at the start, not at MuJoCo's reset state (qpos0 = 0 of the model).
    assert summary["executed_qpos"] == [[1.0]] and summary["success"] is False
    # The same through the Python API, on the same compiled program (the persistent cache).
    settings = load_settings(tmp_path / "task.toml")
    planner = settings.planner(load_task(tmp_path / "task.toml"))
    episode = run_mpc(planner, settings.mpc)
    assert episode.diverged and episode.steps == 0 and "mjWARN_BADQACC" in episode.reason
    assert episode.updates_applied == episode.updates_run == 1
    np.testing.assert_array_equal(episode.qpos, [[1.0]])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["huge_gear.xml", "out.json", "task.toml"]
    assert capfd.readouterr().err == ""


@pytest.mark.e2e
def test_a_diverged_mjx_plant_stops_before_the_step_as_the_c_plant_does(tmp_path, capfd):
    """MJX steps on from the huge gear's acceleration (1e11 > 1e10); the MJX plant makes C
    MuJoCo's test itself and ends the episode at the state before, with the same outcome."""
    from mjx_mppi import load_task
    from mjx_mppi.cli._main import main

    (tmp_path / "huge_gear.xml").write_text(HUGE_GEAR_XML)
    (tmp_path / "task.toml").write_text(HUGE_GEAR_TOML)
    settings = load_settings(tmp_path / "task.toml", plant="mjx")
    planner = settings.planner(load_task(tmp_path / "task.toml"))
    episode = run_mpc(planner, settings.mpc)
    assert episode.diverged and episode.steps == 0 and not episode.success, episode.reason
    assert episode.reason.startswith(
        "the MJX plant diverged at MPC step 0: the acceleration became NaN or above 1e10"
    )
    assert (
        "mjWARN_BADQACC" in episode.reason and "lower the control range or sigma" in episode.reason
    )
    np.testing.assert_array_equal(episode.qpos, [[1.0]])
    assert episode.updates_applied == episode.updates_run == 1
    # The command line: exit 3, one line, the JSON's outcome (the same compiled episode, from the
    # cache).
    assert (
        main(
            [
                "mpc",
                str(tmp_path / "task.toml"),
                "--plant",
                "mjx",
                "--quiet",
                "--json",
                str(tmp_path / "o.json"),
            ]
        )
        == 3
    )
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "mjx-mppi: error: the MJX plant diverged at MPC step 0: "
    ), err
    summary = json.loads((tmp_path / "o.json").read_text())
    assert (
        summary["plant_diverged"] and summary["steps"] == 0 and summary["executed_qpos"] == [[1.0]]
    )


@pytest.mark.e2e
def test_a_run_whose_every_update_was_skipped_says_so_and_exits_3(tmp_path, capfd):
    """sigma = 100 against the control box [-1, 1] under controls = "reject": a sample of the 10
    steps lies inside with probability 0.008^10, so every update finds no feasible sample and
    the plan is the initial mean (zeros, itself feasible)."""
    from mjx_mppi.cli._main import main

    argv = [
        "plan",
        "double_integrator",
        "--samples",
        "16",
        "--iterations",
        "3",
        "--sigma",
        "100",
        "--step-size",
        "mppi",
        "--quiet",
    ]
    assert main(argv + ["--json", str(tmp_path / "out.json")]) == 3
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert lines == [lines[0]] and lines[0].startswith(
        "mjx-mppi: error: every one of the 3 updates was skipped (no feasible sample 3), so the "
        "plan is the initial mean; "
        "acceptance 0.0%"
    ), err
    assert (
        "lower --sigma" in lines[0]
        and "updates         0 of 3 applied (skipped: no feasible sample 3)" in out
    )
    summary = json.loads((tmp_path / "out.json").read_text())
    assert summary["updates_applied"] == 0 and summary["updates_skipped"] == {
        "no feasible sample": 3,
        "non-finite update": 0,
    }
    assert summary["controls"] == [[0.0]] * 10 and summary["no_result"] == lines[0].removeprefix(
        "mjx-mppi: error: "
    )
    # The Python API: the result counts the updates, and an episode of such plans too.
    from mjx_mppi import load_task

    planner = Planner(
        load_task("double_integrator"),
        Settings().replace(num_samples=16, iterations=3, sigma=100.0, step_size="mppi"),
    )
    result = planner.plan()
    assert result.updates_applied == 0 and result.iterations == 3 and result.feasible
    episode = run_mpc(planner, MpcConfig(max_steps=2, goal_tolerance=0.0))
    assert (episode.updates_applied, episode.updates_run, episode.steps) == (0, 6, 2)


def _recordings_of_the_mjx_plant_and_of_no_logged_samples(out, run):
    """``mpc --plant mjx --record`` and ``plan --max-logged-samples 0 --record``: each recording
    and its ``rerun rrd verify``."""
    from conftest import POINT_MASS_TOML, POINT_MASS_XML

    (out / "point_mass.xml").write_text(POINT_MASS_XML)
    (out / "task.toml").write_text(POINT_MASS_TOML)
    done = []
    for name, argv in (
        (
            "mjx_plant",
            [
                "mpc",
                str(out / "task.toml"),
                "--plant",
                "mjx",
                "--controls",
                "clip",
                "--sigma",
                "0.3",
            ],
        ),
        (
            "no_samples",
            [
                "plan",
                "double_integrator",
                "--samples",
                "16",
                "--iterations",
                "3",
                "--sigma",
                "0.3",
                "--max-logged-samples",
                "0",
            ],
        ),
    ):
        rrd = out / f"{name}.rrd"
        result = run(
            [sys.executable, "-m", "mjx_mppi.cli", *argv, "--record", str(rrd), "--quiet"],
            text=True,
            timeout=600,
        )
        done.append((name, result, rrd, _verify(rrd)))
    return done


@pytest.mark.e2e
@pytest.mark.job.with_args(_recordings_of_the_mjx_plant_and_of_no_logged_samples)
def test_recordings_of_the_mjx_plant_and_of_no_logged_samples_are_written(job):
    for name, result, rrd, verified in job[0]:
        assert result.returncode == 0, (name, result.stderr[-3000:])
        assert rrd.stat().st_size > 1000 and verified.returncode == 0, (name, verified.stderr)


def test_no_result_is_none_for_a_run_with_an_applied_update_and_names_why_otherwise():
    from mjx_mppi.cli._summary import no_result, update_fields

    plan = {"iterations": 4, "acceptance_hint": None, **update_fields([0, 1, 2, 1])}
    assert (
        plan["updates_skipped"] == {"no feasible sample": 2, "non-finite update": 1}
        and no_result(plan) is None
    )
    plan.update(update_fields([2, 2, 2, 2]))
    assert no_result(plan) == (
        "every one of the 4 updates was skipped (non-finite update 4), so the plan is the initial "
        "mean; raise --temperature or lower --sigma or --eta"
    )
    episode = {
        "plant": "mujoco",
        "plant_diverged": False,
        "steps": 5,
        "reason": "step limit (5) reached",
        "updates_applied": 1,
        "updates_run": 5,
        "acceptance_hint": "acceptance 0.2% (below 1%): ...",
    }
    assert no_result(episode) is None
    assert no_result({**episode, "updates_applied": 0}).endswith(
        "warm-started initial mean; acceptance 0.2% (below 1%): ..."
    )
    assert no_result(
        {**episode, "steps": 0, "reason": "no feasible plan at MPC step 0"}
    ).startswith("no MPC step was executed: no feasible plan at MPC step 0")
    assert (
        no_result({**episode, "plant_diverged": True, "reason": "the C MuJoCo plant diverged"})
        == "the C MuJoCo plant diverged"
    )
