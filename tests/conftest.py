"""Shared fixtures: bundled tasks and small planners, built once per test session.

Compilation dominates the run time on two CPU cores, so fixtures that compile are
session-scoped and tests reuse their shapes.
"""

import os
import subprocess
import threading
import time
from pathlib import Path

# XLA's CPU backend without LLVM's optimisation passes, for this process and the command-line
# subprocesses (they inherit the environment): compiling, not running, dominates the tests
# (programs of N = 16-256 samples), and level 0 compiles a planner step about 30 % faster
# (Dubins, N = 64, K = 2: 7.0 -> 4.8 s). It changes code generation, not the program; the tests
# that compare two programs bit for bit compile both the same way (one of them, a zero-width
# robust variant against the nominal task, differs in one diagnostic by one float32 ulp at the
# default level), and the rest compare with tolerances. Set before JAX starts its backend; a
# user's own XLA_FLAGS are kept in front.
# Without XLA's new CPU fusion emitters a planner step compiles in 0.63-0.88 of the time and
# runs about as fast (docs/BENCHMARKS.md, "XLA CPU flags", from scripts/xla_cpu_flags.py).
# Subprocess jobs that set XLA_FLAGS themselves (device counts) or run long programs (the paper's
# LQR run, the Dubins K = 10 / K = 1 episodes) take this flag alone, not level 0, which runs a
# step 2.7-4.4 times slower.
FAST_COMPILE_XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false"
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + f" --xla_backend_optimization_level=0 {FAST_COMPILE_XLA_FLAGS}"
    ).strip()

import jax  # noqa: E402 - after XLA_FLAGS
import pytest  # noqa: E402

from mjx_mppi import Planner, Settings, load_task  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def compilation_cache(tmp_path_factory):
    """One JAX persistent compilation cache for the session, in a fresh temporary folder: this
    process (every program, however fast it compiled) and the command line's subprocesses
    (``MJX_MPPI_COMPILATION_CACHE``, read by ``mjx_mppi.cli``) compile an identical program once,
    whichever test or process asks for it first. Planners built by different tests are new
    ``jax.jit`` objects, so JAX's in-memory cache never shares their programs; this one does
    (they are still traced and lowered per planner). Nothing is read from or written to the
    user's own cache (~/.cache/mjx_mppi), and the settings are restored at the end."""
    from jax.experimental.compilation_cache import compilation_cache as jax_cache

    if XDIST_WORKER:  # one cache for every worker of the run (JAX writes each entry atomically)
        location = tmp_path_factory.getbasetemp().parent / "jax_compilation_cache"
        location.mkdir(exist_ok=True)
    else:
        location = tmp_path_factory.mktemp("jax_compilation_cache")
    old_env = os.environ.get("MJX_MPPI_COMPILATION_CACHE")
    settings = {
        "jax_compilation_cache_dir": str(location),
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    old_settings = {name: getattr(jax.config, name) for name in settings}
    os.environ["MJX_MPPI_COMPILATION_CACHE"] = str(location)
    for name, value in settings.items():
        jax.config.update(name, value)
    jax_cache.reset_cache()  # JAX decides once per process whether the cache is used
    yield location
    for name, value in old_settings.items():
        jax.config.update(name, value)
    jax_cache.reset_cache()
    if old_env is None:
        os.environ.pop("MJX_MPPI_COMPILATION_CACHE", None)
    else:
        os.environ["MJX_MPPI_COMPILATION_CACHE"] = old_env


# Set in each worker of ``pytest -n 2`` (pytest-xdist): a worker cannot know in advance which
# tests it will be handed, so it starts a background job only when a test of it asks.
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")


class BackgroundRuns:
    """Jobs of subprocess tests, run in worker threads from the start of the session, so that
    they overlap with the in-process tests: XLA compiles on one core, the machine has two.
    One worker runs the jobs in order while the in-process tests run; once those are done (the
    first test that waits for a job), a second worker takes the jobs not started yet, so both
    cores work through the rest. A test marked ``@pytest.mark.background.with_args(job)``
    (``with_args``: a lone callable would be taken for the decorated test) has
    ``job(out, run)`` called there, once for all the tests marked with the same job (``out``: a
    fresh directory; ``run``: ``BackgroundRuns.run``, whose processes the session kills when it
    ends), and reads ``(return value, out)`` from the ``background`` fixture (a job's exception
    is re-raised). The assertions stay in the tests, on the returned values. Under pytest-xdist
    (``-n 2``) no job is queued at the start: each worker runs the jobs of the tests it is given,
    when the first of them asks, and the workers are the two cores."""

    def __init__(self):
        self._jobs, self._pending, self._current, self._stopped = {}, [], set(), False
        self._lock = threading.Lock()
        self._workers = []

    def add(self, job, out):
        """Queue ``job`` (once, however many tests share it); ``out`` a directory or a callable
        that makes one."""
        if job not in self._jobs:
            out = out() if callable(out) else out
            with self._lock:
                self._jobs[job] = dict(
                    job=job, out=out, done=threading.Event(), value=None, error=None
                )
                self._pending.append(self._jobs[job])

    def start(self):
        self._env = dict(os.environ)
        self._add_worker()

    def _add_worker(self):
        with self._lock:
            if not self._pending or len(self._workers) >= 2:
                return
            worker = threading.Thread(target=self._work, daemon=True)
            self._workers.append(worker)
        worker.start()

    def run(self, command, *, env_changes=None, drop_env=(), timeout=600, **kwargs):
        """``subprocess.run(command, capture_output=True)`` in the environment of the session's
        start (tests that change ``os.environ`` meanwhile do not leak into it), less the
        variables in ``drop_env``, plus ``env_changes``."""
        if self._stopped:
            raise RuntimeError("the test session ended")
        env = {k: v for k, v in self._env.items() if k not in drop_env}
        kwargs["env"] = {**env, **(env_changes or {})}
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.PIPE)
        with subprocess.Popen(command, **kwargs) as process:
            self._current.add(process)
            try:
                stdout, stderr = process.communicate(timeout=timeout)
            finally:
                process.kill()
                self._current.discard(process)
        return subprocess.CompletedProcess(command, process.returncode, stdout, stderr)

    def _work(self):
        while True:
            # a worker leaves the list as it decides to end: _add_worker never counts a finished one
            with self._lock:
                if self._stopped or not self._pending:
                    self._workers.remove(threading.current_thread())
                    return
                entry = self._pending.pop(0)
            entry["started"] = time.monotonic()
            try:
                entry["value"] = entry["job"](entry["out"], self.run)
            except BaseException as error:  # handed to the test
                entry["error"] = error
            entry["seconds"] = time.monotonic() - entry["started"]
            entry["done"].set()

    def result(self, job):
        self._add_worker()  # the in-process tests are done: a second core for the jobs left
        entry = self._jobs[job]
        entry["done"].wait()
        if entry["error"] is not None:
            raise entry["error"]
        return entry["value"], entry["out"]

    def timings(self) -> dict:
        """Wall seconds of each finished job, by its output folder's name, in the order they ran."""
        done = sorted(
            (e for e in self._jobs.values() if "seconds" in e), key=lambda e: e["started"]
        )
        return {Path(e["out"]).name: round(e["seconds"], 1) for e in done}

    def stop(self):
        self._stopped = True
        for process in list(self._current):
            process.kill()


def pytest_collection_modifyitems(config, items):
    """Tests of background jobs run last, when their jobs are done: the in-process tests
    never wait for them (the order of the others is kept; no test depends on another)."""
    items[:] = [i for i in items if i.get_closest_marker("background") is None] + [
        i for i in items if i.get_closest_marker("background") is not None
    ]


@pytest.fixture(scope="session", autouse=True)
def background_runs(request, tmp_path_factory, compilation_cache):
    runs = BackgroundRuns()
    # The jobs of slow tests first, so that the last one to finish is a short one.
    for item in sorted(
        request.session.items, key=lambda item: item.get_closest_marker("slow") is None
    ):
        marker = item.get_closest_marker("background")
        if marker is not None and not XDIST_WORKER:
            runs.add(marker.args[0], _job_folder(tmp_path_factory, marker.args[0]))
    runs.start()
    yield runs
    runs.stop()


@pytest.fixture
def background(request, background_runs):
    """(value, out) of this test's background job (see ``BackgroundRuns``)."""
    marker = request.node.get_closest_marker("background")
    if marker is None:
        raise pytest.UsageError(
            f"{request.node.nodeid} uses the background fixture without a background marker"
        )
    background_runs.add(
        marker.args[0],
        lambda: _job_folder(request.getfixturevalue("tmp_path_factory"), marker.args[0]),
    )
    return background_runs.result(marker.args[0])


def _job_folder(tmp_path_factory, job):
    """A fresh output folder named after ``job``."""
    return tmp_path_factory.mktemp(job.__name__.strip("_")[:40])


def pytest_addoption(parser):
    parser.addoption(
        "--compile-report",
        metavar="PATH",
        default=None,
        help="write PATH (JSON): per test, this process's XLA compilations and the seconds spent "
        "tracing, lowering and compiling (JAX's monitoring events; subprocesses not counted)",
    )


@pytest.fixture(scope="session", autouse=True)
def compile_report(request, background_runs):
    """With ``--compile-report PATH``: which tests spend the session's compile time (where to
    share programs). Each of JAX's duration events is charged to the test running when it fires."""
    path = request.config.getoption("--compile-report")
    if path is None:
        yield None
        return
    import json

    per_test = {}

    def listener(event, duration, **kwargs):
        test = os.environ.get("PYTEST_CURRENT_TEST", "(outside a test)").rsplit(" (", 1)[0]
        row = per_test.setdefault(
            test, {"compiles": 0, "trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0}
        )
        if event.endswith("backend_compile_duration"):
            row["compiles"] += 1
            row["compile_s"] += duration
        elif event.endswith("jaxpr_trace_duration"):
            row["trace_s"] += duration
        elif event.endswith("jaxpr_to_mlir_module_duration"):
            row["lower_s"] += duration

    jax.monitoring.register_event_duration_secs_listener(listener)
    yield per_test
    jax.monitoring.unregister_event_duration_listener(listener)
    rows = sorted(
        per_test.items(), key=lambda kv: -(kv[1]["trace_s"] + kv[1]["lower_s"] + kv[1]["compile_s"])
    )
    with open(path, "w") as f:
        json.dump(
            {"tests": dict(rows), "background_jobs_s": background_runs.timings()}, f, indent=1
        )


@pytest.fixture(scope="session")
def di_task():
    return load_task("double_integrator")


@pytest.fixture(scope="session")
def di_rollout(di_task):
    from mjx_mppi.sim import make_rollout

    return make_rollout(di_task)


@pytest.fixture(scope="session")
def di_qp(di_task):
    from mjx_mppi.baselines._baselines import lqr_qp

    return lqr_qp(di_task)


@pytest.fixture(scope="session")
def small_config():
    return Settings().replace(
        num_samples=64, iterations=5, temperature=1.0, sigma=0.3, step_size="mppi", seed=3
    )


@pytest.fixture(scope="session")
def small_planner(di_task, small_config):
    return Planner(di_task, small_config)


@pytest.fixture
def compile_counter():
    """Counts XLA backend compilations through JAX's own monitoring events."""
    events = []

    def listener(event, duration, **kwargs):
        if "backend_compile" in event:
            events.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    yield events
    jax.monitoring.unregister_event_duration_listener(listener)


POINT_MASS_XML = """<mujoco model="point_mass">
  <option timestep="0.05"/>
  <worldbody>
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom type="sphere" size="0.05" mass="1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="ux" joint="x" ctrlrange="-1 1"/>
    <motor name="uy" joint="y" ctrlrange="-1 1"/>
  </actuator>
</mujoco>"""

# The reproduction, small: actuators with ctrlrange -1..1, the default sigma = 1 and
# controls = "reject": with T nu = 40 decisions a sample lies inside the box with probability
# P(|z| < 1)^40 = 0.683^40 = 2.4e-7, so every sample is rejected.
POINT_MASS_TOML = """model = "point_mass.xml"
horizon = 20
body = "mass"
[start]
qpos = [0.5, 0.5]
[cost]
qpos_weight = [1.0, 1.0]
control_weight = [0.01, 0.01]
[planner]
num_samples = 16
iterations = 2
[mpc]
max_steps = 3
goal_tolerance = 0.01
"""


@pytest.fixture(scope="session")
def point_mass_file(tmp_path_factory):
    """A task file of a 2-D point mass (two slide joints, two motors with ctrlrange -1..1)."""
    folder = tmp_path_factory.mktemp("point_mass")
    (folder / "point_mass.xml").write_text(POINT_MASS_XML)
    path = folder / "point_mass.toml"
    path.write_text(POINT_MASS_TOML)
    return path
