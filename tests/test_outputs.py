"""Output paths: no user file clobbered, nothing opened that blocks, JSON written atomically,
and a full disk ending a recorded run with one line and a readable recording.

The corpus (OUTPUT_CASES) runs each case through the CLI in this process: exit status 2, one
line on stderr naming the option and the fix, no traceback, no compilation, and every file that
existed before (the task, its MJCF, the user's files) byte for byte the same afterwards.
"""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import mujoco
import pytest

from mjx_mppi._outputs import (
    OutputError,
    check_targets,
    is_recording,
    is_summary,
    write_atomic,
)
from mjx_mppi.cli._main import main
from mjx_mppi.tasks import models_dir

REPO = Path(__file__).resolve().parent.parent
DI_TOML = (models_dir() / "double_integrator.toml").read_text()
INCLUDE_XML = """<mujoco>
  <include file="parts.xml"/>
  <actuator><motor joint="x" ctrlrange="-1 1"/></actuator>
</mujoco>"""
PARTS_XML = """<mujoco><worldbody><body name="mass"><joint name="x" type="slide"/>
      <geom size=".1" mass="1"/></body>
</worldbody></mujoco>"""


def _task(tmp_path: Path) -> Path:
    """The double integrator task and its MJCF, copied into ``tmp_path``."""
    shutil.copy(models_dir() / "double_integrator.xml", tmp_path / "double_integrator.xml")
    (tmp_path / "task.toml").write_text(DI_TOML)
    return tmp_path / "task.toml"


def _included_task(tmp_path: Path) -> Path:
    """A task whose MJCF includes another file."""
    (tmp_path / "scene.xml").write_text(INCLUDE_XML)
    (tmp_path / "parts.xml").write_text(PARTS_XML)
    (tmp_path / "inc.toml").write_text('model = "scene.xml"\nhorizon = 3\nbody = "mass"\n')
    return tmp_path / "inc.toml"


def _recording(path: Path) -> Path:
    """A real (small) recording of ours at ``path``."""
    from mjx_mppi.recording._recorder import Recorder

    with Recorder(path, mujoco.MjModel.from_xml_path(str(models_dir() / "double_integrator.xml"))):
        pass
    return path


def _notes(tmp_path: Path) -> Path:
    (tmp_path / "notes.txt").write_text("my notes, not a recording\n")
    return tmp_path / "notes.txt"


def _fifo(tmp_path: Path) -> Path:
    os.mkfifo(tmp_path / "pipe")
    return tmp_path / "pipe"


def _links(tmp_path: Path) -> tuple[Path, Path]:
    """``run.rrd`` and a symbolic link to it."""
    target = _recording(tmp_path / "run.rrd")
    (tmp_path / "link.json").symlink_to(target)
    return target, tmp_path / "link.json"


# (name, argv from tmp_path, expected fragment of the one stderr line: the option, the problem, the
# fix)
OUTPUT_CASES = [
    (
        "json over the task file",
        lambda t: ["plan", str(_task(t)), "--json", str(t / "task.toml")],
        "is an input of this run",
    ),
    (
        "json over the task file with force",
        lambda t: ["plan", str(_task(t)), "--json", str(t / "task.toml"), "--force"],
        "writing there would destroy it; choose another path",
    ),
    (
        "record over the mjcf",
        lambda t: ["plan", str(_task(t)), "--record", str(t / "double_integrator.xml"), "--force"],
        "is an input of this run",
    ),
    (
        "json over an included mjcf",
        lambda t: ["plan", str(_included_task(t)), "--json", str(t / "parts.xml"), "--force"],
        "is an input of this run",
    ),
    (
        "record over a text file",
        lambda t: ["plan", "double_integrator", "--record", str(_notes(t))],
        "exists and is not a Rerun recording of mjx-mppi; choose another path, or pass --force",
    ),
    (
        "json over a text file",
        lambda t: ["plan", "double_integrator", "--json", str(_notes(t))],
        "exists and is not a JSON summary of mjx-mppi",
    ),
    (
        "json over a recording",
        lambda t: ["plan", "double_integrator", "--json", str(_recording(t / "old.rrd"))],
        "is not a JSON summary",
    ),
    (
        "record and json the same new file",
        lambda t: ["plan", "double_integrator", "--record", str(t / "x"), "--json", str(t / "x")],
        "is also the --record file; give each output its own",
    ),
    (
        "json a link to the recording",
        lambda t: [
            "plan",
            "double_integrator",
            "--record",
            str(_links(t)[0]),
            "--json",
            str(t / "link.json"),
            "--force",
        ],
        "is also the --record file",
    ),
    (
        "json a fifo",
        lambda t: ["plan", "double_integrator", "--json", str(_fifo(t))],
        "is a FIFO (named pipe), not a regular",
    ),
    (
        "record a fifo",
        lambda t: ["plan", "double_integrator", "--record", str(_fifo(t)), "--force"],
        "is a FIFO",
    ),
    (
        "json a full device",
        lambda t: ["plan", "double_integrator", "--json", "/dev/full"],
        "is a character device, not a regular file; give the path of a file",
    ),
    (
        "record the null device",
        lambda t: ["plan", "double_integrator", "--record", "/dev/null"],
        "is a character device",
    ),
    (
        "json a directory",
        lambda t: ["plan", "double_integrator", "--json", str(t)],
        "is a directory; give a file path",
    ),
    (
        "json name too long",
        lambda t: ["plan", "double_integrator", "--json", str(t / ("x" * 300 + ".json"))],
        "File name too long; use a shorter file name",
    ),
    (
        "json below a file",
        lambda t: ["plan", "double_integrator", "--json", str(_notes(t) / "x.json")],
        "Not a directory; choose another path",
    ),
    (
        "bad input keeps an old recording",
        lambda t: [
            "plan",
            "double_integrator",
            "--record",
            str(_recording(t / "good.rrd")),
            "--sigma",
            "-1",
        ],
        "sigma must be",
    ),
    (
        "bad task keeps an old recording",
        lambda t: ["plan", str(t / "missing.toml"), "--record", str(_recording(t / "good.rrd"))],
        "does not exist",
    ),
]


def _checksums(folder: Path) -> dict[str, str]:
    """SHA-256 of every regular file below ``folder`` (links and FIFOs by their kind)."""
    out = {}
    for path in sorted(folder.rglob("*")):
        if path.is_symlink() or not path.is_file():
            out[str(path)] = "link" if path.is_symlink() else "other"
        else:
            out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def _within(seconds: float, function, *args):
    """``function(*args)`` in a thread (its value, or its exception raised here): a FIFO opened
    by mistake would block forever, not fail."""
    done = []

    def call():
        try:
            done.append((True, function(*args)))
        except Exception as error:  # handed back to the test
            done.append((False, error))

    worker = threading.Thread(target=call, daemon=True)
    worker.start()
    worker.join(seconds)
    assert done, f"{function.__name__}{args} did not return within {seconds} s"
    returned, value = done[0]
    if not returned:
        raise value
    return value


def _main_within(argv, seconds: float) -> int:
    return _within(seconds, main, argv)


@pytest.mark.parametrize(
    "name, make_argv, expected", OUTPUT_CASES, ids=[c[0] for c in OUTPUT_CASES]
)
def test_bad_output_path(name, make_argv, expected, tmp_path, capsys, compile_counter):
    argv = make_argv(tmp_path) + ["--quiet"]
    before, compiles = _checksums(tmp_path), len(compile_counter)
    capsys.readouterr()
    assert _main_within(argv, 60) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mjx-mppi: error:") and "Traceback" not in err, (
        err
    )
    assert expected in lines[0]
    if not name.startswith("bad"):  # the output path's problem: the option is named
        assert ("--json" if "--json" in argv else "--record") in lines[0]
    assert _checksums(tmp_path) == before, "a file that existed before was changed or created"
    assert len(compile_counter) == compiles


def test_ours_are_recognised_and_force_replaces_only_foreign_files(tmp_path):
    ours, legacy, notes = tmp_path / "s.json", tmp_path / "old.json", _notes(tmp_path)
    write_atomic("--json", ours, json.dumps({"schema": "mjx_mppi.summary/1", "task": "t"}))
    legacy.write_text(
        json.dumps({"task": "t", "plan_choice": "mean"})
    )  # written before the schema key
    (tmp_path / "empty").touch()
    assert is_summary(ours) and is_summary(legacy) and not is_summary(notes)
    rrd = _recording(tmp_path / "run.rrd")
    assert is_recording(rrd)
    # Not ours: a user file that begins like a recording, a recording cut short (no footer),
    # another application's recording.
    data = rrd.read_bytes()
    lookalikes = {
        "magic": b"RRF2" + b"my own notes, 46 bytes of them.............",
        "cut short": data[: len(data) // 2],
        "other application": data.replace(b"mjx_mppi", b"someapp_"),
    }
    for name, content in lookalikes.items():
        (tmp_path / f"{name}.rrd").write_bytes(content)
        assert not is_recording(tmp_path / f"{name}.rrd"), name
        with pytest.raises(OutputError, match="is not a Rerun recording of mjx-mppi"):
            check_targets({"--record": str(tmp_path / f"{name}.rrd")})
    targets = check_targets({"--record": str(rrd), "--json": str(legacy)})
    assert targets == {"--record": rrd.resolve(), "--json": legacy.resolve()}
    assert (
        check_targets({"--json": str(tmp_path / "empty")})["--json"]
        == (tmp_path / "empty").resolve()
    )
    with pytest.raises(OutputError, match="--force"):
        check_targets({"--json": str(notes)})
    assert check_targets({"--json": str(notes)}, force=True)["--json"] == notes.resolve()
    for kind in ("/dev/null", str(_fifo(tmp_path))):  # --force never lets a device or FIFO through
        with pytest.raises(OutputError, match="not a regular file"):
            check_targets({"--record": kind}, force=True)


def test_the_python_recorder_refuses_a_fifo_a_directory_and_a_device(tmp_path):
    from mjx_mppi.recording._recorder import Recorder

    model = mujoco.MjModel.from_xml_path(str(models_dir() / "double_integrator.xml"))
    for path, message in (
        (_fifo(tmp_path), "is a FIFO"),
        (tmp_path, "is a directory"),
        ("/dev/null", "is a character device"),
    ):
        with pytest.raises(ValueError, match=f"Recorder path {path}: {message}"):
            _within(30, Recorder, path, model)


def test_json_is_replaced_atomically_and_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "s.json"
    write_atomic("--json", path, "old")
    os.chmod(path, 0o640)
    write_atomic("--json", path, "new")
    assert path.read_text() == "new" and (path.stat().st_mode & 0o777) == 0o640

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(
        OutputError,
        match=r"--json .*s.json: could not be written \(No space left on device\); free",
    ):
        write_atomic("--json", path, "newer")
    assert path.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


def _unshare_works() -> bool:
    try:
        return (
            subprocess.run(["unshare", "-m", "true"], capture_output=True, timeout=30).returncode
            == 0
        )
    except (OSError, subprocess.TimeoutExpired):
        return False


def _in_a_small_tmpfs(
    script: str, size: str = "256k", timeout: float = 120
) -> subprocess.CompletedProcess:
    """``script`` (Python, the tmpfs at $FULL) in a private mount namespace with a tmpfs of
    ``size``."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(
            [str(REPO), str(REPO / "tests"), os.environ.get("PYTHONPATH", "")]
        ),
    }
    shell = f'mount -t tmpfs -o size={size} tmpfs "$FULL" && exec "{sys.executable}" -c "$SCRIPT"'
    return subprocess.run(
        ["unshare", "-m", "sh", "-c", shell],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**env, "FULL": "/mnt", "SCRIPT": script},
    )


RECORD_UNTIL_FULL = """
import sys, time
import mujoco
from test_record import SCENE, synthetic_run
from mjx_mppi.recording._recorder import Recorder, RecordingWriteError
recorder = Recorder("/mnt/run.rrd", mujoco.MjModel.from_xml_string(SCENE))
start = time.monotonic()
try:
    for call in range(10000):
        run = synthetic_run(call, num_iterations=2, num_logged=8, num_samples=64, horizon=10)
        recorder.log_iterations(*run)
        recorder.flush()
except RecordingWriteError as error:
    print("raised after", call, "calls:", error, file=sys.stderr)
recorder.close()  # idempotent: the error was raised already, the file is closed
import subprocess
verify = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", "--check-footers",
                         "false", "/mnt/run.rrd"], capture_output=True, text=True)
print(verify.returncode, round(time.monotonic() - start, 1))
"""


@pytest.mark.skipif(
    not _unshare_works(), reason="needs `unshare -m` (root or user namespaces) for a small tmpfs"
)
def test_a_full_disk_raises_once_and_leaves_a_readable_recording():
    """A real full disk (a 256 kB tmpfs): Rerun's own file sink would log two lines and hang
    in the next flush; the relay raises ``RecordingWriteError`` and the file verifies."""
    result = _in_a_small_tmpfs(RECORD_UNTIL_FULL)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "No space left on device" in result.stderr and "raised after" in result.stderr
    assert "ERROR" not in result.stderr and "Traceback" not in result.stderr, result.stderr
    status, seconds = result.stdout.split()
    assert status == "0" and float(seconds) < 60


def test_a_failing_write_is_raised_by_the_next_flush_and_the_file_stays_readable(
    tmp_path, monkeypatch
):
    """The same without a tmpfs: the relay's write fails after 200 kB (as ENOSPC would)."""
    from mjx_mppi.recording import _file as record_file
    from mjx_mppi.recording._recorder import Recorder, RecordingWriteError
    from test_record import SCENE, synthetic_run

    write = record_file.FileRelay._write

    def fail_after(self, chunk):
        if self.written + len(chunk) > 200_000:
            self.error = OSError(28, "No space left on device")
        write(self, chunk)

    monkeypatch.setattr(record_file.FileRelay, "_write", fail_after)
    path = tmp_path / "run.rrd"
    recorder = Recorder(path, mujoco.MjModel.from_xml_string(SCENE))
    with pytest.raises(
        RecordingWriteError, match=r"run.rrd: the recording could not be written \(No space left"
    ):
        for call in range(1000):
            recorder.log_iterations(
                *synthetic_run(call, num_iterations=2, num_logged=8, num_samples=64, horizon=10)
            )
            recorder.flush()
    recorder.close()
    assert 0 < path.stat().st_size <= 200_000
    verify = subprocess.run(
        [sys.executable, "-m", "rerun_cli", "rrd", "verify", "--check-footers", "false", str(path)],
        capture_output=True,
        text=True,
    )
    assert verify.returncode == 0, verify.stderr


PLAN_ONTO_A_FULL_DISK = """
import sys
from mjx_mppi.cli._main import main
sys.exit(main(["plan", "double_integrator", "--samples", "64", "--iterations", "3000",
               "--sigma", "0.3", "--max-logged-samples", "4", "--record", "/mnt/run.rrd",
               "--json", "{json}", "--quiet"]))
"""


def _plan_onto_a_full_disk(out, run):
    if not _unshare_works():
        return None
    env = {
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
        "FULL": "/mnt",
        "SCRIPT": PLAN_ONTO_A_FULL_DISK.format(json=out / "run.json"),
    }
    shell = (
        'mount -t tmpfs -o size=300k tmpfs "$FULL" && "$0" -c "$SCRIPT"; status=$?; '
        'cp /mnt/run.rrd "$1"; exit $status'
    )
    result = run(
        ["unshare", "-m", "sh", "-c", shell, sys.executable, str(out / "copy.rrd")],
        env_changes=env,
        text=True,
        timeout=900,
    )
    verify = subprocess.run(
        [
            sys.executable,
            "-m",
            "rerun_cli",
            "rrd",
            "verify",
            "--check-footers",
            "false",
            str(out / "copy.rrd"),
        ],
        capture_output=True,
        text=True,
    )
    return result, verify


@pytest.mark.e2e
@pytest.mark.job.with_args(_plan_onto_a_full_disk)
def test_a_plan_recorded_onto_a_full_disk_ends_with_one_line_and_keeps_its_summary(job):
    done, out = job
    if done is None:
        pytest.skip("needs `unshare -m` for a small tmpfs")
    result, verify = done
    assert result.returncode == 2, result.stderr[-3000:]
    lines = [line for line in result.stderr.splitlines() if line.startswith("mjx-mppi:")]
    assert (
        len(lines) == 1
        and "/mnt/run.rrd: the recording could not be written (No space left" in lines[0]
    )
    assert "Traceback" not in result.stderr and "ERROR" not in result.stderr
    assert (
        "(stopped: the recording could not be written)" in result.stdout
    )  # the summary, printed first
    summary = json.loads((out / "run.json").read_text())
    assert summary["schema"] == "mjx_mppi.summary/1" and 0 < summary["iterations"] < 3000
    assert "No space left" in summary["recording_error"]
    assert verify.returncode == 0, verify.stderr


@pytest.mark.parametrize(
    "name, edit, command, expected",
    [
        (
            "a goal coordinate beyond nq",
            lambda text: text + "\n[mpc]\ngoal_coordinates = [5]\n",
            "mpc",
            "goal_coordinates [5] must be qpos indices below nq = 1",
        ),
        (
            "the Lipschitz rule on a flat cost",
            lambda text: text.replace("weight = [1.0]", "weight = [0.0]"),
            "plan",
            "step_size='lipschitz' needs a cost with finite, positive curvature",
        ),
    ],
)
def test_a_run_refused_after_setup_leaves_no_recording(
    name, edit, command, expected, tmp_path, capsys
):
    """Refusals that need the model or a compiled rollout (a goal test, the constant step's
    rule) come before the recording's file is created: exit 2, one line, no file, and an old
    recording of ours at the path is kept."""
    task = _task(tmp_path)
    task.write_text(edit(task.read_text()))
    for target in (tmp_path / "new.rrd", _recording(tmp_path / "old.rrd")):
        before = target.read_bytes() if target.exists() else None
        argv = [command, str(task), "--record", str(target), "--step-size", "lipschitz", "--quiet"]
        assert main(argv) == 2, name
        err = capsys.readouterr().err.strip()
        assert expected in err and "\n" not in err, err
        assert (target.read_bytes() if target.exists() else None) == before
