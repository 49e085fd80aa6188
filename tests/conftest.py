"""Shared fixtures: bundled tasks and small planners, built once per test session.

Compilation dominates the run time on two CPU cores, so fixtures that compile are
session-scoped and tests reuse their shapes.
"""

import os
import subprocess

# XLA's CPU backend without LLVM's optimisation passes and without the new fusion emitters, for
# this process and the command-line subprocesses (they inherit the environment): compiling, not
# running, dominates the tests (docs/BENCHMARKS.md, "XLA CPU flags"). It changes code
# generation, not the program; the tests that compare two programs bit for bit compile both the
# same way, and the rest compare with tolerances. Set before JAX starts its backend; a user's own
# XLA_FLAGS are kept in front. Subprocess jobs that set XLA_FLAGS themselves (device counts) or
# run long programs (the paper's LQR run, the Dubins episodes) take the second flag alone: level
# 0 runs a step several times slower.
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


# Set in each worker of ``pytest -n 2`` (pytest-xdist).
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")

# The environment of the session's start: tests that change ``os.environ`` meanwhile do not leak
# into the subprocesses of ``run_process``.
SESSION_ENV = dict(os.environ)


def run_process(command, *, env_changes=None, drop_env=(), timeout=600, **kwargs):
    """``subprocess.run(command, capture_output=True)`` in the environment of the session's
    start, less the variables in ``drop_env``, plus ``env_changes``."""
    env = {k: v for k, v in SESSION_ENV.items() if k not in drop_env}
    kwargs["env"] = {**env, **(env_changes or {})}
    kwargs.setdefault("stdout", subprocess.PIPE)
    kwargs.setdefault("stderr", subprocess.PIPE)
    return subprocess.run(command, timeout=timeout, **kwargs)


_JOBS = {}


def pytest_collection_modifyitems(config, items):
    """Tests that share a job (``@pytest.mark.job.with_args(job)``) run in one pytest-xdist
    worker (``--dist loadgroup``), so the job runs once; they come first (the order of the
    others kept), so that the long subprocess jobs do not end the run with one worker idle."""
    items.sort(key=lambda item: item.get_closest_marker("job") is None)
    for item in items:
        marker = item.get_closest_marker("job")
        if marker is not None:
            job = marker.args[0]  # a job factory names each job it makes (``__name__``)
            item.add_marker(pytest.mark.xdist_group(f"{job.__module__}.{job.__name__}"))


@pytest.fixture
def job(request, tmp_path_factory):
    """``(value, out)`` of the test's job: ``job(out, run_process)`` called once per session for
    every test marked with the same job (``out``: a fresh directory); a job's exception is
    re-raised in each of its tests. The assertions stay in the tests."""
    marker = request.node.get_closest_marker("job")
    if marker is None:
        raise pytest.UsageError(f"{request.node.nodeid} uses the job fixture without a job marker")
    function = marker.args[0]
    if function not in _JOBS:
        out = tmp_path_factory.mktemp(function.__name__.strip("_")[:40])
        try:
            _JOBS[function] = (function(out, run_process), out, None)
        except Exception as error:  # handed to every test of the job
            _JOBS[function] = (None, out, error)
    value, out, error = _JOBS[function]
    if error is not None:
        raise error
    return value, out


def pytest_addoption(parser):
    parser.addoption(
        "--compile-report",
        metavar="PATH",
        default=None,
        help="write PATH (JSON): per test, this process's XLA compilations and the seconds spent "
        "tracing, lowering and compiling (JAX's monitoring events; subprocesses not counted)",
    )


@pytest.fixture(scope="session", autouse=True)
def compile_report(request):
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
        json.dump({"tests": dict(rows)}, f, indent=1)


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


def write_point_mass(folder, xml: str = POINT_MASS_XML, toml: str = POINT_MASS_TOML):
    """The point mass's MJCF and task file written into ``folder``: the task file's path."""
    (folder / "point_mass.xml").write_text(xml)
    path = folder / "point_mass.toml"
    path.write_text(toml)
    return path


@pytest.fixture(scope="session")
def point_mass_file(tmp_path_factory):
    """A task file of a 2-D point mass (two slide joints, two motors with ctrlrange -1..1)."""
    return write_point_mass(tmp_path_factory.mktemp("point_mass"))
