"""Recordings written from synthetic planner output, read back with Rerun's own reader."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from mjx_mppi.core._types import IterationInfo, iteration_info  # noqa: E402
from mjx_mppi.recording import Recorder, read_summary  # noqa: E402
from mjx_mppi.recording._blueprint import SCALAR_FIELDS  # noqa: E402
from mjx_mppi.recording._read import executed_path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

SCENE = """
<mujoco>
  <asset>
    <material name="orange" rgba="1 0.5 0 1"/>
    <mesh name="tetrahedron" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="3 2 0.1" rgba="0.3 0.3 0.3 1"/>
    <geom name="pillar" type="capsule" size="0.2" fromto="1 1 0 1 1 1" material="orange"/>
    <geom name="drum" type="cylinder" size="0.3 0.25" pos="-1 1 0.25" rgba="0 0 1 1"/>
    <geom name="crate" type="box" size="0.1 0.2 0.3" pos="1 -1 0.3" euler="0 0 30"/>
    <geom name="egg" type="ellipsoid" size="0.3 0.2 0.1" pos="-1 -1 0.1"/>
    <geom name="rock" type="mesh" mesh="tetrahedron" pos="2 0 0"/>
    <geom name="collision_only" type="sphere" size="0.1" group="3"/>
    <geom name="invisible" type="sphere" size="0.1" rgba="1 1 1 0"/>
    <body name="car" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom name="chassis" type="sphere" size="0.1"/>
    </body>
  </worldbody>
</mujoco>
"""
DRAWN_GEOMS = ("floor", "pillar", "drum", "crate", "egg", "rock")


def synthetic_run(seed, num_iterations, num_logged, num_samples, horizon, nu=2):
    """The planner's ``IterationInfo`` (as diagnostics and trace: the pair ``log_iterations``
    takes) of a synthetic run: random paths, about a quarter infeasible, weights summing to 1.

    The last iteration has no feasible sample (status 1, inf best cost, all weights 0), as the
    planner reports it.
    """
    rng = np.random.default_rng(seed)
    k, m, n, t = num_iterations, num_logged, num_samples, horizon
    feasible_all = rng.random((k, n)) > 0.25
    feasible_all[-1] = False
    weights = rng.exponential(size=(k, n)) * feasible_all
    totals = weights.sum(axis=1, keepdims=True)
    weights = np.divide(weights, totals, out=np.zeros_like(weights), where=totals > 0)
    logged = np.stack([rng.choice(n, m, replace=False) for _ in range(k)])
    best = np.where(feasible_all.any(axis=1), rng.random(k), np.inf)
    status = np.where(feasible_all.any(axis=1), 0, 1)
    info = iteration_info(
        free_energy=rng.random(k),
        mean_cost=rng.random(k),
        best_sample_cost=best,
        grad_norm=rng.random(k),
        ess=rng.random(k) * n,
        acceptance=feasible_all.mean(axis=1),
        step_size=np.ones(k),
        status=status,
        mean=rng.standard_normal((k, t, nu)),
        sample_positions=np.cumsum(rng.standard_normal((k, m, t + 1, 3)), axis=2),
        sample_weights=np.take_along_axis(weights, logged, axis=1),
        sample_feasible=np.take_along_axis(feasible_all, logged, axis=1),
        weights=weights,
        mean_positions=np.cumsum(rng.standard_normal((k, t + 1, 3)), axis=2),
    )
    return info, info


def rows(path, entity_path, column):
    """{iteration (or None if static): value} of one column of one entity."""
    values = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != "/" + entity_path:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        times = batch.column("iteration").to_pylist() if "iteration" in batch.schema.names else None
        for row, value in enumerate(batch.column(column).to_pylist()):
            values[None if times is None else times[row]] = value
    return values


def bar_chart_values(value):
    """The 1-D values of a logged BarChart cell (a one-element list of tensors)."""
    (tensor,) = value
    return np.asarray(tensor["buffer"])


def verify(path, *extra):
    return subprocess.run(
        [sys.executable, "-m", "rerun_cli", "rrd", "verify", *extra, str(path)],
        capture_output=True,
        text=True,
    )


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(SCENE)


@pytest.fixture(scope="module")
def recording(model, tmp_path_factory):
    """Two plan calls of 3 and 2 iterations, as chunks of one plan."""
    path = tmp_path_factory.mktemp("record") / "run.rrd"
    first = synthetic_run(0, num_iterations=3, num_logged=6, num_samples=40, horizon=5)
    second = synthetic_run(1, num_iterations=2, num_logged=6, num_samples=40, horizon=5)
    data = mujoco.MjData(model)
    data.qpos[:] = [0.5, -0.25]
    with Recorder(path, model, data) as recorder:
        assert recorder.log_iterations(*first) == range(0, 3)
        assert recorder.log_iterations(*second) == range(3, 5)
    return path, [first, second]


def concatenated(runs):
    """The runs' Diagnostics and Trace fields joined along K."""
    diagnostics = IterationInfo(*[np.concatenate(f) for f in zip(*(d for d, _ in runs))])
    trace = diagnostics
    return diagnostics, trace


def test_entity_paths_and_iterations(recording):
    path, _ = recording
    summary = read_summary(path)
    expected = {f"scene/world/{name}" for name in DRAWN_GEOMS} | {"scene/car/chassis"}
    expected |= {f"diagnostics/{name}" for name in SCALAR_FIELDS} | {"diagnostics/events"}
    expected |= {"plan/samples/feasible", "plan/samples/infeasible", "plan/mean"}
    expected |= {"plan/controls/0", "plan/controls/1", "weights/histogram", "weights/sorted"}
    assert expected <= summary.entity_paths
    assert not {"scene/world/collision_only", "scene/world/invisible"} & summary.entity_paths
    assert summary.iterations == (0, 1, 2, 3, 4)
    assert summary.mpc_steps == ()
    assert summary.num_blueprints == 1


def test_closed_file_verifies_with_footer(recording):
    path, _ = recording
    result = verify(path)
    assert result.returncode == 0, result.stderr


def test_strips_and_weights_per_iteration(recording):
    path, runs = recording
    _, trace = concatenated(runs)
    feasible = rows(path, "plan/samples/feasible", "LineStrips3D:strips")
    infeasible = rows(path, "plan/samples/infeasible", "LineStrips3D:strips")
    logged_weights = rows(path, "plan/samples/feasible", "weight")
    mean = rows(path, "plan/mean", "LineStrips3D:strips")
    num_iterations, num_logged = trace.sample_feasible.shape
    assert sorted(feasible) == sorted(infeasible) == sorted(mean) == list(range(num_iterations))
    for k in range(num_iterations):
        mask = trace.sample_feasible[k]
        assert len(feasible[k]) + len(infeasible[k]) == num_logged
        assert len(feasible[k]) == mask.sum()
        expected = trace.sample_positions[k][mask]
        np.testing.assert_allclose(
            np.reshape(feasible[k], expected.shape), expected, rtol=1e-6, atol=1e-6
        )
        weights = np.asarray(logged_weights[k] or [])
        assert np.all(weights >= 0)
        np.testing.assert_allclose(weights, trace.sample_weights[k][mask])
        assert len(mean[k]) == 1


def test_histogram_counts_every_weight(recording):
    path, runs = recording
    _, trace = concatenated(runs)
    histogram = rows(path, "weights/histogram", "BarChart:values")
    sorted_weights = rows(path, "weights/sorted", "BarChart:values")
    num_samples = trace.weights.shape[1]
    for k in range(trace.weights.shape[0]):
        assert bar_chart_values(histogram[k]).sum() == num_samples
        logged = bar_chart_values(sorted_weights[k])
        np.testing.assert_allclose(logged, np.sort(trace.weights[k])[::-1])
        assert np.all(np.diff(logged) <= 0)


def test_non_finite_scalars_are_skipped(recording):
    path, runs = recording
    diagnostics, _ = concatenated(runs)
    best = rows(path, "diagnostics/best_sample_cost", "Scalars:scalars")
    finite = np.flatnonzero(np.isfinite(diagnostics.best_sample_cost))
    assert sorted(best) == finite.tolist()
    np.testing.assert_allclose([best[k][0] for k in finite], diagnostics.best_sample_cost[finite])
    events = rows(path, "diagnostics/events", "TextLog:text")
    assert sorted(events) == np.flatnonzero(diagnostics.status != 0).tolist()


def test_scene_geoms_match_model(recording, model):
    path, _ = recording
    translations = rows(path, "scene/world/crate", "Transform3D:translation")[None]
    np.testing.assert_allclose(translations, [[1.0, -1.0, 0.3]], atol=1e-6)
    quaternion = rows(path, "scene/world/crate", "Transform3D:quaternion")[None]
    half_angle = np.deg2rad(15.0)
    np.testing.assert_allclose(
        quaternion, [[0, 0, np.sin(half_angle), np.cos(half_angle)]], atol=1e-6
    )
    np.testing.assert_allclose(
        rows(path, "scene/world/crate", "Boxes3D:half_sizes")[None], [[0.1, 0.2, 0.3]], atol=1e-6
    )
    # Capsule: Rerun's starts at its origin, so it is shifted down by half its length.
    np.testing.assert_allclose(rows(path, "scene/world/pillar", "Capsules3D:lengths")[None], [1.0])
    np.testing.assert_allclose(
        rows(path, "scene/world/pillar", "Capsules3D:translations")[None], [[0, 0, -0.5]]
    )
    np.testing.assert_allclose(
        rows(path, "scene/world/pillar", "Transform3D:translation")[None], [[1, 1, 0.5]], atol=1e-6
    )
    np.testing.assert_allclose(rows(path, "scene/world/drum", "Cylinders3D:lengths")[None], [0.5])
    np.testing.assert_allclose(
        rows(path, "scene/world/egg", "Ellipsoids3D:half_sizes")[None], [[0.3, 0.2, 0.1]], atol=1e-6
    )
    faces = rows(path, "scene/world/rock", "Mesh3D:triangle_indices")[None]
    assert len(faces) == model.mesh_facenum[0]
    floor = np.asarray(rows(path, "scene/world/floor", "Mesh3D:vertex_positions")[None])
    np.testing.assert_allclose(np.abs(floor), [[3, 2, 0]] * 4)
    # Colours: the material's when the geom keeps the default rgba; packed as 0xRRGGBBAA.
    assert rows(path, "scene/world/pillar", "Capsules3D:colors")[None] == [0xFF8000FF]
    assert rows(path, "scene/world/drum", "Cylinders3D:colors")[None] == [0x0000FFFF]
    # A moving body's geoms sit in its frame; the body is posed at the start state passed in
    # (not at qpos0), on the iteration timeline, not statically (a static pose would win over
    # every later one).
    np.testing.assert_allclose(
        rows(path, "scene/car/chassis", "Transform3D:translation")[None], [[0, 0, 0]]
    )
    car = rows(path, "scene/car", "Transform3D:translation")
    assert list(car) == [0]
    np.testing.assert_allclose(car[0], [[0.5, -0.25, 0.1]], atol=1e-6)


def test_mpc_steps_carry_both_timelines(model, tmp_path):
    path = tmp_path / "mpc.rrd"
    with Recorder(path, model, mpc_metrics=("cost", "solve_time")) as recorder:
        for step in range(3):
            recorder.log_iterations(
                *synthetic_run(step, num_iterations=2, num_logged=4, num_samples=16, horizon=3),
                mpc_step=step,
            )
            recorder.log_mpc_step(
                step,
                executed_positions=np.zeros((step + 1, 3)),
                plan_positions=np.ones((4, 3)),
                metrics={"cost": float(step), "solve_time": np.nan if step == 1 else 0.01},
            )
        with pytest.raises(ValueError, match="mpc_metrics"):
            recorder.log_mpc_step(3, np.zeros((4, 3)), np.ones((4, 3)), {"acceptance": 1.0})
    summary = read_summary(path)
    assert summary.iterations == tuple(range(6))
    assert summary.mpc_steps == (0, 1, 2)
    mpc_entities = {"mpc/executed/part/0", "mpc/plan", "mpc/metrics/cost", "mpc/metrics/solve_time"}
    assert mpc_entities <= summary.entity_paths

    mpc_step_of_iteration = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/plan/mean" and chunk.timeline_names:  # not the static line style
            assert "mpc_step" in chunk.timeline_names
            batch = chunk.to_record_batch()
            mpc_step_of_iteration.update(
                zip(batch.column("iteration").to_pylist(), batch.column("mpc_step").to_pylist())
            )
    assert mpc_step_of_iteration == {k: k // 2 for k in range(6)}

    solve_times = set()
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path.startswith("/mpc/executed"):
            assert "iteration" not in chunk.timeline_names
        if chunk.entity_path == "/mpc/metrics/solve_time":
            solve_times.update(batch.column("mpc_step").to_pylist())
    assert [len(executed_path(path, step)) for step in range(3)] == [1, 2, 3]
    assert solve_times == {0, 2}


def test_a_long_executed_path_is_logged_in_parts_of_constant_size(model, tmp_path):
    """600 MPC steps: each logs only its part of the path (at most PART_STATES + 1 points), and
    the parts joined are the whole path at every step, as the viewer shows it."""
    from mjx_mppi.recording._samples import PART_STATES

    path, steps = tmp_path / "long.rrd", 600
    executed = np.cumsum(np.random.default_rng(0).normal(size=(steps + 1, 3)), axis=0).astype(
        np.float32
    )
    with Recorder(path, model, mpc_metrics=("cost",)) as recorder:
        for step in range(steps):
            recorder.log_mpc_step(step, executed[: step + 2], np.ones((4, 3)), {"cost": 0.0})
    longest = 0
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/mpc/executed/part/"):
            strips = chunk.to_record_batch().column("LineStrips3D:strips").to_pylist()
            longest = max(longest, *(len(row[0]) for row in strips))
    assert longest == PART_STATES + 1 and steps + 1 > 2 * PART_STATES
    for step in (0, PART_STATES - 2, PART_STATES - 1, PART_STATES, 2 * PART_STATES + 7, steps - 1):
        np.testing.assert_allclose(executed_path(path, step), executed[: step + 2], atol=1e-6)


def test_rejects_bad_input(model, tmp_path):
    diagnostics, trace = synthetic_run(0, num_iterations=2, num_logged=8, num_samples=16, horizon=3)
    with Recorder(tmp_path / "bad.rrd", model, max_logged_samples=4) as recorder:
        with pytest.raises(ValueError, match="max_logged_samples=4"):
            recorder.log_iterations(diagnostics, trace)
        with pytest.raises(ValueError, match="diagnostics.ess"):
            recorder.log_iterations(diagnostics._replace(ess=diagnostics.ess[:1]))
        with pytest.raises(ValueError, match="trace.weights"):
            small = synthetic_run(0, num_iterations=2, num_logged=4, num_samples=16, horizon=3)
            recorder.log_iterations(small[0], small[1]._replace(weights=small[1].weights[0]))
        # A rejected call consumes no iteration numbers.
        assert recorder.next_iteration == 0
    with pytest.raises(RuntimeError, match="closed"):
        recorder.log_iterations(diagnostics)
    with pytest.raises(ValueError, match="max_logged_samples"):
        Recorder(tmp_path / "bad2.rrd", model, max_logged_samples=0)


def test_file_size_at_default_sizes(model, tmp_path):
    """10 iterations, M = 64 logged of N = 1024, T = 20: a few MB at most."""
    path = tmp_path / "size.rrd"
    run = synthetic_run(0, num_iterations=10, num_logged=64, num_samples=1024, horizon=20)
    with Recorder(path, model) as recorder:
        recorder.log_iterations(*run)
    assert path.stat().st_size < 2_000_000


CHILD = """
import sys
import time

import mujoco

sys.path.insert(0, {tests!r})
from test_record import SCENE, synthetic_run

from mjx_mppi.recording._recorder import Recorder

recorder = Recorder(sys.argv[1], mujoco.MjModel.from_xml_string(SCENE))
for call in range(1000):
    run = synthetic_run(call, num_iterations=2, num_logged=8, num_samples=64, horizon=10)
    iterations = recorder.log_iterations(*run)
    recorder.flush()
    print(iterations[-1], flush=True)
    time.sleep(0.01)
"""


def test_sigkill_leaves_every_flushed_iteration(tmp_path):
    path = tmp_path / "killed.rrd"
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(CHILD.format(tests=str(REPO / "tests"))))
    python_path = [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(python_path)}
    child = subprocess.Popen(
        [sys.executable, str(script), str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    reported = []
    deadline = time.monotonic() + 60
    while len(reported) < 4 and time.monotonic() < deadline:
        line = child.stdout.readline()
        if not line:
            break
        reported.append(int(line))
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert len(reported) == 4, child.stderr.read()
    assert child.returncode == -signal.SIGKILL

    # No footer: it is written on close, which a killed process never reaches.
    result = verify(path, "--check-footers", "false")
    assert result.returncode == 0, result.stderr
    # The kill may land inside a write; the repair copies every whole message.
    repaired = tmp_path / "repaired.rrd"
    merge = [sys.executable, "-m", "rerun_cli", "rrd", "merge", "--continue-on-error"]
    subprocess.run([*merge, str(path), "-o", str(repaired)], check=True, capture_output=True)
    flushed = set(range(reported[-1] + 1))
    assert flushed <= set(read_summary(repaired).iterations)
    # Scalars bypass Rerun's batcher (send_columns); per-iteration entities are the ones that
    # need the flush.
    for entity_path in ("plan/mean", "weights/sorted"):
        assert flushed <= set(rows(repaired, entity_path, "rerun.controls.RowId"))


def test_import_mjx_mppi_does_not_import_rerun():
    code = "import sys, mjx_mppi; sys.exit('rerun' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr or "import mjx_mppi imported rerun"


def test_the_recorder_takes_the_planners_typed_results_only(tmp_path):
    """A stand-in with the right fields is refused by type, naming what to pass instead."""
    from typing import NamedTuple

    class Diagnostics(NamedTuple):
        free_energy: np.ndarray
        mean: np.ndarray

    info, _ = synthetic_run(0, num_iterations=2, num_logged=2, num_samples=4, horizon=3)
    with Recorder(tmp_path / "run.rrd", mujoco.MjModel.from_xml_string(SCENE)) as recorder:
        with pytest.raises(
            TypeError, match=r"takes the planner's IterationInfo as diagnostics .*got Diagnostics"
        ):
            recorder.log_iterations(Diagnostics(info.free_energy, info.mean))
        with pytest.raises(TypeError, match=r"as trace .*got tuple"):
            recorder.log_iterations(info, tuple(info))
        assert recorder.log_iterations(info, info) == range(0, 2)
