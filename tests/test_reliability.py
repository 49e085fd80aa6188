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

from mjx_mppi.families import GaussianFamily
from mjx_mppi import MpcConfig, run_mpc
from mjx_mppi import Planner, PlannerConfig
from mjx_mppi import make_task, models_dir

DI_XML = models_dir() / "double_integrator.xml"


def test_samples_with_non_finite_states_are_infeasible_and_controls_stay_finite(tmp_path):
    # A motor gear of 1e37: after 5 unit steps x_5 = 1e37 (4.5 u_0 + 3.5 u_1 + ... + 0.5 u_4),
    # which overflows float32 (3.4e38) when that sum exceeds ~34: with sigma = 5 about a
    # third of the samples go to inf (then NaN), the rest stay finite. log1p keeps the
    # finite samples' costs finite.
    xml = DI_XML.read_text().replace('gear="1" ctrllimited="true" ctrlrange="-1 1"', 'gear="1e37"')
    (tmp_path / "unstable.xml").write_text(xml)
    task = make_task(tmp_path / "unstable.xml", horizon=5, qpos0=[0.0], cost=lambda t: jnp.sum(jnp.log1p(jnp.abs(t.qpos))))
    planner = Planner(task, PlannerConfig(num_samples=64, iterations=4, sigma=5.0, seed=0))
    result = planner.plan()
    d = result.diagnostics
    assert result.iterations == 4
    # Counted per cause (columns: control bound, state bound, non-finite state, collision, Warp
    # buffer overflow): the only cause here is the non-finite state, so it alone accounts for
    # the rejected samples.
    control, state, non_finite, collision, overflow = d.infeasible_samples.T
    assert np.all(non_finite > 0) and np.all(d.acceptance < 1) and np.all(d.acceptance > 0)
    assert np.isclose(d.acceptance, 1 - non_finite / 64).all()
    assert not (control.any() or state.any() or collision.any() or overflow.any())
    assert np.isfinite(result.controls).all() and result.feasible
    assert not any(np.isnan(np.asarray(x)).any() for x in d._replace(lipschitz_estimate=0.0))  # L_hat: not computed


def test_planner_state_stays_finite_under_random_hyperparameters(di_task):
    """1000 seeded draws of tau, sigma, eta and start states, one compiled vmapped update."""
    planner = Planner(di_task, PlannerConfig(num_samples=16, iterations=1, step_size="fixed", seed=0))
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
        family=GaussianFamily(sigma=jnp.broadcast_to(jnp.asarray(sigma, f32)[:, None, None], (n, 10, 1))),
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
        np.testing.assert_array_equal(np.isinf(np.asarray(info.free_energy)), np.asarray(info.acceptance) == 0)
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
        command = [sys.executable, "-m", "mjx_mppi.cli", "plan", "double_integrator", "--samples", "64", "--iterations", "150",
                   "--sigma", "0.3", "--seed", "7", "--max-logged-samples", "4", "--record", str(rrd), "--json", str(summary), "--quiet"]
        done.append((run(command, env_changes=env_changes, text=True, timeout=600), rrd, summary))
    return done


@pytest.mark.slow
@pytest.mark.background.with_args(_two_seeded_plans)
def test_same_seed_gives_bitwise_the_same_plan_and_recording_in_separate_processes(background):
    outputs = []
    for result, rrd, summary in background[0]:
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


def test_long_mpc_soak_does_not_recompile_or_grow_memory(di_task):
    # sigma = 0.1 keeps sampled velocities (a random walk over 10 steps) inside |v| <= 1.
    planner = Planner(di_task, PlannerConfig(num_samples=32, iterations=1, sigma=0.1, seed=0))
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


# SIGINT as in a terminal: a pytest started in the background of a non-interactive shell
# ignores SIGINT, and a child that inherits SIG_IGN never raises KeyboardInterrupt. This shim
# restores the default disposition and execs the command (no preexec_fn: the job runs in a
# thread of a multithreaded JAX process, which must not fork Python code).
_DEFAULT_SIGINT = "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.executable, [sys.executable, *sys.argv[1:]])"


def _interrupted_run(sig):
    def job(out, run):
        rrd, summary = out / "long.rrd", out / "long.json"
        command = [sys.executable, "-c", _DEFAULT_SIGINT, "-m", "mjx_mppi.cli", "plan", "double_integrator", "--samples", "64",
                   "--iterations", "100000", "--sigma", "0.3", "--max-logged-samples", "4", "--record", str(rrd),
                   "--json", str(summary), "--quiet"]
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
        return dict(returncode=process.returncode, out=out_text, err=err_text, rrd=rrd, summary=summary, verified=verified)

    job.__name__ = f"interrupted_run_{signal.Signals(sig).name}"
    return job


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig",
    [pytest.param(sig, marks=pytest.mark.background.with_args(_interrupted_run(sig))) for sig in (signal.SIGINT, signal.SIGKILL)],
)
def test_interrupted_or_killed_run_leaves_a_verifiable_recording(sig, background):
    from mjx_mppi.record import read_summary

    done, _ = background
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
