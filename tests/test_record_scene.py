"""Recordings that show the robot move, its goal and the traced sites' sample paths, read back
with Rerun's own reader (``rerun.chunk.RrdReader``) and checked against C MuJoCo.

Host-only tests drive a `Recorder` with states stepped in C MuJoCo (no planner); the last
test runs ``mjx-mppi mpc`` on a two-link arm and checks what the file holds against MuJoCo's
``site_xpos`` of the executed states and of the logged mean controls.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from mjx_mppi import make_task  # noqa: E402
from mjx_mppi.recording import Recorder, read_summary  # noqa: E402
from mjx_mppi.recording._read import executed_path  # noqa: E402
from mjx_mppi.recording._state import geom_roles  # noqa: E402

# A two-link arm reaching for a mocap target, a free ball, a pillar and a floor, all left at
# MuJoCo's default grey but the ball.
ARM = """
<mujoco model="reacher">
  <option timestep="0.02"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.1"/>
    <geom name="pillar" type="capsule" size="0.05" fromto="-0.6 0.6 -0.1 -0.6 0.6 0.3"/>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 0 1" damping="0.05"/>
      <geom name="upper_link" type="capsule" fromto="0 0 0 0.4 0 0" size="0.03" mass="0.5"/>
      <body name="lower" pos="0.4 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" damping="0.05"/>
        <geom name="lower_link" type="capsule" fromto="0 0 0 0.4 0 0" size="0.025" mass="0.3"/>
        <site name="fingertip" pos="0.4 0 0" size="0.02"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.2 0.5 0">
      <geom name="target_marker" type="sphere" size="0.03" contype="0" conaffinity="0"/>
    </body>
    <body name="ball" pos="1 1 0">
      <freejoint/>
      <geom name="ball" type="sphere" size="0.1" rgba="1 0 1 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder" ctrlrange="-2 2"/>
    <motor name="elbow" joint="elbow" ctrlrange="-2 2"/>
  </actuator>
</mujoco>
"""

# A pusher (a sphere on two slides) and a free ball on a floor: contact moves the ball.
PUSHER = """
<mujoco model="pusher">
  <option timestep="0.01"/>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1"/>
    <body name="pusher" pos="0 0 0.1">
      <joint name="px" type="slide" axis="1 0 0"/>
      <joint name="py" type="slide" axis="0 1 0"/>
      <geom name="pusher" type="sphere" size="0.1" mass="2"/>
    </body>
    <body name="ball" pos="0.35 0.05 0.1">
      <freejoint/>
      <geom name="ball" type="sphere" size="0.1" mass="0.2"/>
    </body>
  </worldbody>
  <actuator>
    <velocity joint="px" kv="50" ctrlrange="-1 1"/>
    <velocity joint="py" kv="50" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


def chunks_of(path, entity_path):
    """Record batches of one entity's chunks, in file order."""
    return [
        chunk.to_record_batch()
        for chunk in RrdReader(path).stream()
        if chunk.entity_path == "/" + entity_path
    ]


def column(path, entity_path, name, timeline=None):
    """{timeline value (None if static): value} of one component of one entity."""
    values = {}
    for batch in chunks_of(path, entity_path):
        if name not in batch.schema.names or (
            timeline is not None and timeline not in batch.schema.names
        ):
            continue
        times = (
            batch.column(timeline).to_pylist() if timeline is not None else [None] * batch.num_rows
        )
        for t, value in zip(times, batch.column(name).to_pylist()):
            if value is not None:
                values[t] = value
    return values


def pose_at(path, entity_path, timeline):
    """{t: (translation (3,), quaternion xyzw (4,))} of a Transform3D entity on ``timeline``."""
    translations = column(path, entity_path, "Transform3D:translation", timeline)
    quaternions = column(path, entity_path, "Transform3D:quaternion", timeline)
    return {t: (np.ravel(translations[t]), np.ravel(quaternions[t])) for t in translations}


def compose(parent, child):
    """World position of a child frame's origin: parent (translation, xyzw) applied to child's
    translation."""
    (translation, xyzw), (local, _) = parent, child
    rotation = np.empty(9)
    mujoco.mju_quat2Mat(rotation, np.roll(xyzw, 1))
    return translation + rotation.reshape(3, 3) @ local


def verify(path, *extra):
    rerun = Path(sys.executable).parent / "rerun"
    return subprocess.run(
        [str(rerun), "rrd", "verify", *extra, str(path)], capture_output=True, text=True
    )


def test_geom_roles_and_colours(tmp_path):
    model = mujoco.MjModel.from_xml_string(ARM)
    pillar = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "pillar")
    task = SimpleNamespace(obstacles=SimpleNamespace(obstacle_geoms=(pillar,)))
    roles = dict(zip((model.geom(i).name for i in range(model.ngeom)), geom_roles(model, task)))
    assert roles == {
        "floor": "world",
        "pillar": "obstacle",
        "upper_link": "robot",
        "lower_link": "robot",
        "target_marker": "target",
        "ball": "object",
    }

    path = tmp_path / "roles.rrd"
    Recorder(path, model).close()
    components = {
        ("world", "floor"): "Mesh3D:albedo_factor",
        ("upper", "upper_link"): "Capsules3D:colors",
        ("ball", "ball"): "Ellipsoids3D:colors",
        ("world", "pillar"): "Capsules3D:colors",
    }
    colours = {
        name: np.ravel(column(path, f"scene/{body}/{name}", component)[None])[0]
        for (body, name), component in components.items()
    }
    # Default-grey geoms take their role's colour (robot, world differ); the ball keeps its own.
    assert colours["ball"] == 0xFF00FFFF
    assert len({colours["floor"], colours["upper_link"], colours["ball"]}) == 3
    # Without a task nothing is an obstacle: the pillar is world geometry.
    assert colours["pillar"] == colours["floor"]
    assert column(path, "scene/world/pillar", "role")[None] == ["world"]


def pushed_episode(model, steps=60):
    """C MuJoCo states (steps+1, nq) of the pusher driven at the ball."""
    data = mujoco.MjData(model)
    states = [data.qpos.copy()]
    for _ in range(steps):
        data.ctrl[:] = [1.0, 0.1]
        mujoco.mj_step(model, data)
        states.append(data.qpos.copy())
    return np.array(states)


def test_pushed_ball_pose_matches_the_plant(tmp_path):
    task = make_task(
        mujoco.MjModel.from_xml_string(PUSHER),
        horizon=5,
        body="pusher",
        bodies=[dict(name="ball", target=[1.5, 0.0, 0.1])],
    )
    model = task.mj_model
    states = pushed_episode(model)
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ball")
    path = tmp_path / "push.rrd"
    data = mujoco.MjData(model)
    with Recorder.for_task(path, task, mpc_metrics=("cost",)) as recorder:
        for step, qpos in enumerate(states[1:]):
            executed = states[: step + 2, :2]
            recorder.log_mpc_step(
                step,
                np.c_[executed, np.zeros(len(executed))],
                np.zeros((6, 3)),
                {"cost": 0.0},
                qpos=qpos,
            )
    assert verify(path).returncode == 0, verify(path).stderr

    poses = pose_at(path, "scene/ball", "mpc_step")
    assert sorted(poses) == list(range(len(states) - 1))
    for step, (translation, xyzw) in poses.items():
        data.qpos[:] = states[step + 1]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(translation, data.xpos[ball], atol=1e-6)
        np.testing.assert_allclose(xyzw, np.roll(data.xquat[ball], -1), atol=1e-6)
    # The ball was pushed, so a pose frozen at the start would fail the loop above.
    assert np.linalg.norm(poses[len(states) - 2][0] - poses[0][0]) > 0.05
    # The traced body's executed path and its goal point.
    executed = np.asarray(executed_path(path, len(states) - 2, "mpc/executed/body/ball"))
    np.testing.assert_allclose(executed[-1], poses[len(states) - 2][0], atol=1e-6)
    assert len(executed) == len(states)
    np.testing.assert_allclose(
        column(path, "goal/body/ball", "Points3D:positions", "mpc_step")[3], [[1.5, 0, 0.1]]
    )


def test_moved_target_moves_the_goal_and_the_mocap_body(tmp_path):
    task = make_task(
        mujoco.MjModel.from_xml_string(ARM),
        horizon=4,
        body="lower",
        sites=[dict(name="fingertip", mocap="target", weight=1.0)],
    )
    path = tmp_path / "moved.rrd"
    moved = task.params["mocap_pos"] + [0.1, -0.3, 0.0]
    with Recorder.for_task(path, task, every=2) as recorder:
        for step in range(4):
            qpos = task.qpos0.copy()
            qpos[:2] += 0.1 * step
            params = {"mocap_pos": moved} if step >= 2 else None
            recorder.log_mpc_step(
                step, np.zeros((1, 3)), np.zeros((5, 3)), {}, qpos=qpos, params=params
            )
    goal = column(path, "goal/site/fingertip", "Points3D:positions", "mpc_step")
    # every=2: steps 0 and 2 logged; the goal follows the mocap body from step 2 on.
    assert sorted(goal) == [0, 2]
    np.testing.assert_allclose(goal[0], task.params["mocap_pos"], atol=1e-6)
    np.testing.assert_allclose(goal[2], moved, atol=1e-6)
    np.testing.assert_allclose(pose_at(path, "scene/target", "mpc_step")[2][0], moved[0], atol=1e-6)
    # The start state is drawn on the iteration timeline (a plan's view), not statically.
    np.testing.assert_allclose(
        column(path, "goal/site/fingertip", "Points3D:positions", "iteration")[0],
        task.params["mocap_pos"],
        atol=1e-6,
    )


def test_record_every_thins_the_iterations_paths_not_their_diagnostics(tmp_path):
    from test_record import synthetic_run  # the planner-shaped output of tests/test_record.py

    path = tmp_path / "every.rrd"
    with Recorder(path, mujoco.MjModel.from_xml_string(ARM), every=2) as recorder:
        recorder.log_iterations(
            *synthetic_run(0, num_iterations=3, num_logged=4, num_samples=16, horizon=3)
        )
        recorder.log_iterations(
            *synthetic_run(1, num_iterations=2, num_logged=4, num_samples=16, horizon=3)
        )
    assert sorted(column(path, "diagnostics/free_energy", "Scalars:scalars", "iteration")) == [
        0,
        1,
        2,
        3,
        4,
    ]
    for entity_path, component in (
        ("plan/mean", "LineStrips3D:strips"),
        ("weights/sorted", "BarChart:values"),
        ("plan/controls/0", "BarChart:values"),
    ):
        assert sorted(column(path, entity_path, component, "iteration")) == [0, 2, 4], entity_path


def c_mujoco_tip_path(model, qpos0, controls):
    """(T+1, 3) fingertip positions stepping ``controls`` (T, 2) in C MuJoCo from rest at
    ``qpos0``."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    mujoco.mj_kinematics(model, data)
    path = [data.site_xpos[0].copy()]
    for u in controls:
        data.ctrl[:] = u
        mujoco.mj_step(model, data)
        mujoco.mj_kinematics(model, data)
        path.append(data.site_xpos[0].copy())
    return np.array(path)


class ViewerServer:
    """``rerun --port PORT --save FILE``: a viewer-less gRPC server that writes what it receives."""

    def __init__(self, received: Path) -> None:
        self.port, self.received = free_port(), received
        rerun = Path(sys.executable).parent / "rerun"
        self.url = f"rerun+http://127.0.0.1:{self.port}/proxy"
        # SIGINT back to its default in the child: a pytest started in the job (nohup, `&`,
        # CI runners) ignores SIGINT, the server inherits that, and then Ctrl-C never stops it.
        self.log = received.with_suffix(".log").open("wb")
        self.process = subprocess.Popen(
            [str(rerun), "--port", str(self.port), "--save", str(received)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        deadline = time.monotonic() + 30
        while socket.socket().connect_ex(("127.0.0.1", self.port)) != 0:
            assert time.monotonic() < deadline and self.process.poll() is None, (
                "the gRPC server did not start"
            )
            time.sleep(0.2)

    def stop(self) -> None:
        """Ctrl-C, as a user would: the server writes what it has and exits."""
        self.process.send_signal(signal.SIGINT)
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            tail = Path(self.log.name).read_text(errors="replace")[-2000:]
            raise AssertionError(
                f"rerun --save did not stop within 30 s of SIGINT; its log ends:\n{tail}"
            ) from None
        finally:
            self.log.close()


def free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.e2e
def test_stream_to_a_live_viewer_alongside_the_file(tmp_path):
    from test_record import synthetic_run  # the planner-shaped output of tests/test_record.py

    server = ViewerServer(tmp_path / "received.rrd")
    try:
        model = mujoco.MjModel.from_xml_string(ARM)
        with Recorder(tmp_path / "file.rrd", model, connect=server.url) as recorder:
            for call in range(3):
                recorder.log_iterations(
                    *synthetic_run(call, num_iterations=2, num_logged=4, num_samples=16, horizon=3)
                )
    finally:
        server.stop()
    assert (
        read_summary(server.received).iterations
        == read_summary(tmp_path / "file.rrd").iterations
        == tuple(range(6))
    )
    with pytest.raises(ConnectionError, match="no Rerun viewer answered"):
        Recorder(None, model, connect=f"rerun+http://127.0.0.1:{free_port()}/proxy")


ARM_TASK = """
model = "arm.xml"
horizon = 8
body = "lower"
[[cost.site]]
name = "fingertip"
mocap = "target"
weight = 10.0
[cost]
control_weight = [0.001, 0.001]
[bounds]
controls = "clip"
[planner]
num_samples = 16
iterations = 2
sigma = 1.0
temperature = 0.1
[mpc]
max_steps = 5
goal = { site = "fingertip", tolerance = 0.01 }
"""


def _arm_command(out, command, *args):
    """``mjx-mppi COMMAND arm.toml ARGS`` on one XLA device as in this process (the task
    written to ``out``), for a job job (tests/conftest.py)."""
    (out / "arm.xml").write_text(ARM)
    (out / "arm.toml").write_text(ARM_TASK)
    return [sys.executable, "-m", "mjx_mppi.cli", command, str(out / "arm.toml"), *args]


def _arm_mpc(out, run):
    rrd, summary = out / "arm.rrd", out / "arm.json"
    command = _arm_command(
        out,
        "mpc",
        "--record",
        str(rrd),
        "--max-logged-samples",
        "4",
        "--json",
        str(summary),
        "--quiet",
        "--no-shard-samples",
    )
    return run(command, env_changes={"MJX_MPPI_CPU_DEVICES": "1"}, text=True)


@pytest.fixture
def arm_episode(job):
    """``mjx-mppi mpc`` on the arm, recorded: (recording, JSON summary, model)."""
    result, out = job
    assert result.returncode == 0, result.stderr[-3000:]
    return (
        out / "arm.rrd",
        json.loads((out / "arm.json").read_text()),
        mujoco.MjModel.from_xml_string(ARM),
    )


@pytest.mark.e2e
@pytest.mark.job.with_args(_arm_mpc)
def test_arm_end_effector_pose_equals_site_xpos_at_each_mpc_step(arm_episode):
    rrd, summary, model = arm_episode
    assert verify(rrd).returncode == 0, verify(rrd).stderr
    executed = np.array(summary["executed_qpos"])
    data = mujoco.MjData(model)
    upper, lower = pose_at(rrd, "scene/upper", "mpc_step"), pose_at(rrd, "scene/lower", "mpc_step")
    site = pose_at(rrd, "scene/lower/sites/fingertip", None)[None]
    assert sorted(lower) == list(range(summary["steps"]))
    tips = []
    for step in lower:
        data.qpos[:] = executed[step + 1]
        mujoco.mj_kinematics(model, data)
        # The logged lower link's pose composed with the site's static offset: the fingertip.
        tips.append(compose(lower[step], site))
        np.testing.assert_allclose(tips[-1], data.site_xpos[0], atol=1e-5)
        np.testing.assert_allclose(upper[step][0], data.xpos[1], atol=1e-6)
    assert np.ptp(np.array(tips), axis=0).max() > 1e-3, "the arm did not move"


@pytest.mark.e2e
@pytest.mark.job.with_args(_arm_mpc)
def test_arm_traced_mean_path_equals_c_mujoco_under_the_logged_controls(arm_episode):
    rrd, summary, model = arm_episode
    executed = np.array(summary["executed_qpos"])
    mean_paths = column(rrd, "plan/site/fingertip/mean", "LineStrips3D:strips", "iteration")
    feasible = column(rrd, "plan/site/fingertip/feasible", "LineStrips3D:strips", "iteration")
    mpc_step = {}
    for batch in chunks_of(rrd, "plan/site/fingertip/mean"):
        if "iteration" in batch.schema.names:  # not the static line style
            mpc_step.update(
                zip(batch.column("iteration").to_pylist(), batch.column("mpc_step").to_pylist())
            )
    controls = [column(rrd, f"plan/controls/{j}", "BarChart:values", "iteration") for j in range(2)]
    data = mujoco.MjData(model)
    assert sorted(mean_paths) == list(range(2 * summary["steps"]))
    for iteration, strips in mean_paths.items():
        assert len(feasible[iteration]) == 4  # clip: every logged sample is feasible
        mean = np.stack([np.asarray(c[iteration][0]["buffer"]) for c in controls], axis=1)
        mujoco.mj_resetData(model, data)
        data.qpos[:] = executed[mpc_step[iteration]]
        mujoco.mj_kinematics(model, data)
        # Every mean path starts at the fingertip of the state planned from; the whole path is
        # checked where that state's velocity is known (the start, at rest): the JSON holds
        # the executed qpos only.
        np.testing.assert_allclose(strips[0][0], data.site_xpos[0], atol=1e-5)
        if mpc_step[iteration] == 0:
            path = c_mujoco_tip_path(model, executed[0], np.clip(mean, -2, 2))
            np.testing.assert_allclose(np.asarray(strips[0]), path, atol=1e-4)
    summary_paths = read_summary(rrd).entity_paths
    assert {
        "goal/site/fingertip",
        "mpc/executed/site/fingertip/part/0",
        "mpc/plan/site/fingertip",
        "plan/site/fingertip/infeasible",
        "scene/target",
    } <= summary_paths


def _arm_plan_streamed(out, run):
    server = ViewerServer(out / "received.rrd")
    try:
        command = _arm_command(
            out,
            "plan",
            "--iterations",
            "4",
            "--connect",
            server.url,
            "--record-every",
            "2",
            "--max-logged-samples",
            "4",
            "--json",
            str(out / "plan.json"),
            "--quiet",
        )
        result = run(command, env_changes={"MJX_MPPI_CPU_DEVICES": "1"}, text=True)
    finally:
        server.stop()
    return result, server


@pytest.mark.e2e
@pytest.mark.job.with_args(_arm_plan_streamed)
def test_arm_plan_streamed_live_every_second_iteration_moves_along_the_plan(job):
    """``mjx-mppi plan --connect URL --record-every 2``, no file: the viewer receives every
    iteration's diagnostics, every second one's paths, and the arm posed along the chosen plan
    where C MuJoCo puts it under the plan's controls."""
    (result, server), tmp_path = job
    assert result.returncode == 0, result.stderr[-3000:]
    rrd, summary = server.received, json.loads((tmp_path / "plan.json").read_text())
    assert summary["viewer"] == server.url and "recording" not in summary
    assert read_summary(rrd).iterations == (0, 1, 2, 3)
    assert sorted(column(rrd, "plan/site/fingertip/mean", "LineStrips3D:strips", "iteration")) == [
        0,
        2,
    ]
    model = mujoco.MjModel.from_xml_string(ARM)
    expected = c_mujoco_tip_path(model, model.qpos0, np.array(summary["controls"]))
    lower = pose_at(rrd, "scene/lower", "plan_step")
    site = pose_at(rrd, "scene/lower/sites/fingertip", None)[None]
    assert sorted(lower) == list(range(len(expected)))
    np.testing.assert_allclose(
        [compose(lower[t], site) for t in sorted(lower)], expected, atol=1e-4
    )
    chosen = column(rrd, "plan/chosen/site/fingertip", "LineStrips3D:strips", "plan_step")[0][0]
    np.testing.assert_allclose(chosen, expected, atol=1e-4)
