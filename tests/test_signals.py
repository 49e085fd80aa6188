"""SIGINT and SIGTERM in each phase of a run: compiling, planning, MPC, writing.

Each case starts ``mjx-mppi`` (the console entry point) in a child that logs the phases it
enters, sends the signal 0.5 s into the phase, and checks: exit status 130 / 143 within a few
seconds of the signal, exactly one ``mjx-mppi:`` line on stderr naming the signal, no
traceback (XLA's garbage-collection callback used to swallow Ctrl-C with one), the JSON
complete wherever anything ran, and a recording that Rerun verifies.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

# Most seconds from the signal to the process's end (the docs promise "a second or two"; the
# MPC case evaluates the executed cost, an eager JAX computation of a new length, first).
LIMIT_S = {"compiling": 3.0, "planning": 3.0, "running MPC": 4.0, "writing": 4.0}
# The real-time episode also joins its planner thread and writes its recording after the episode.
REALTIME = "running MPC in real time"
LIMIT_S[REALTIME] = 6.0


def _logged(phase: str) -> str:
    """The phase the command logs for a case (a real-time episode runs MPC too)."""
    return "running MPC" if phase == REALTIME else phase


SHIM = """
import os, signal, sys, time
# As in a terminal: a job pytest ignores SIGINT.
signal.signal(signal.SIGINT, signal.default_int_handler)
from mjx_mppi.cli import _main as cli
from mjx_mppi.cli import _interrupts as interrupts
from mjx_mppi.cli import _summary as summary
log = open(os.environ["MJX_MPPI_TEST_PHASES"], "a", buffering=1)
set_phase = interrupts.Interrupts.set_phase
def logged(self, phase, on_stuck=None):
    set_phase(self, phase, on_stuck)
    if phase != getattr(self, "_logged_phase", None):
        self._logged_phase = phase
        log.write(phase + "\\n")
interrupts.Interrupts.set_phase = logged
delay = float(os.environ.get("MJX_MPPI_TEST_SLOW_WRITE", "0"))
if delay:
    write_atomic = summary.write_atomic
    def slow(option, path, text):
        time.sleep(delay)
        write_atomic(option, path, text)
    summary.write_atomic = slow
sys.exit(cli.console_main())
"""


def _command(phase: str, out) -> tuple[list[str], dict]:
    """The command line and environment changes of one case (small sizes)."""
    # --step-size mppi (eta = 1): no phase depends on the step size, and it skips the Lipschitz
    # rule's Hessian program.
    common = [
        "--samples",
        "16",
        "--step-size",
        "mppi",
        "--max-logged-samples",
        "4",
        "--record",
        str(out / "run.rrd"),
        "--json",
        str(out / "run.json"),
        "--quiet",
    ]
    if phase == REALTIME:  # conftest's point mass at 20 Hz, paced to the wall clock
        from conftest import write_point_mass

        task = str(write_point_mass(out))
        return ["mpc", task, "--realtime", "--max-steps", "100000", *common], {}
    if (
        phase == "running MPC"
    ):  # sigma 0.1 keeps the double integrator's plans feasible for thousands of steps
        return [
            "mpc",
            "double_integrator",
            "--sigma",
            "0.1",
            "--iterations",
            "1",
            "--max-steps",
            "100000",
            "--goal-tolerance",
            "0",
            *common,
        ], {}
    common += ["--sigma", "0.3"]
    iterations = "200" if phase == "writing" else "100000"
    env = (
        {"MJX_MPPI_COMPILATION_CACHE": "off"} if phase == "compiling" else {}
    )  # a compilation long enough to hit
    env.update({"MJX_MPPI_TEST_SLOW_WRITE": "3"} if phase == "writing" else {})
    return ["plan", "double_integrator", "--iterations", iterations, *common], env


def _verify(path, footers: bool):
    command = [sys.executable, "-m", "rerun_cli", "rrd", "verify", str(path)]
    command[-1:-1] = [] if footers else ["--check-footers", "false"]
    return subprocess.run(command, capture_output=True, text=True)


def _signalled(phase: str, sig: signal.Signals):
    def job(out, run):
        argv, env_changes = _command(phase, out)
        phases = out / "phases.txt"
        phases.touch()
        env = {**os.environ, "MJX_MPPI_TEST_PHASES": str(phases), **env_changes}
        process = subprocess.Popen(
            [sys.executable, "-c", SHIM, *argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        try:
            deadline = time.monotonic() + 600
            while (
                _logged(phase) not in phases.read_text().splitlines()
                and process.poll() is None
                and time.monotonic() < deadline
            ):
                time.sleep(0.05)
            time.sleep(0.5)
            sent = time.monotonic()
            process.send_signal(sig)
            stdout, stderr = process.communicate(timeout=120)
            seconds = time.monotonic() - sent
        finally:
            process.kill()
        rrd = out / "run.rrd"
        return dict(
            returncode=process.returncode,
            seconds=seconds,
            out=stdout,
            err=stderr,
            phases=phases.read_text(),
            json=out / "run.json",
            verified=_verify(rrd, footers=phase != "compiling") if rrd.exists() else None,
        )

    job.__name__ = f"signalled_{phase.replace(' ', '_')}_{sig.name}"
    return job


CASES = [
    (phase, sig)
    for phase in ("compiling", "planning", "writing", "running MPC")
    for sig in (signal.SIGINT, signal.SIGTERM)
] + [(REALTIME, signal.SIGINT)]


@pytest.mark.e2e
@pytest.mark.parametrize(
    "phase, sig",
    [
        pytest.param(phase, sig, marks=pytest.mark.job.with_args(_signalled(phase, sig)))
        for phase, sig in CASES
    ],
    ids=[f"{phase}-{sig.name}" for phase, sig in CASES],
)
def test_a_signal_ends_the_run_at_once_with_one_line_and_what_ran(phase, sig, job):
    done, _ = job
    err = done["err"]
    assert _logged(phase) in done["phases"].splitlines(), (done["phases"], err[-3000:])
    assert done["returncode"] == {signal.SIGINT: 130, signal.SIGTERM: 143}[sig], err[-3000:]
    print(f"{phase} {sig.name}: exit {done['seconds']:.2f} s after the signal")
    assert done["seconds"] < LIMIT_S[phase]
    lines = [line for line in err.splitlines() if line.startswith("mjx-mppi:")]
    assert len(lines) == 1 and f"interrupted by {sig.name}" in lines[0], err[-3000:]
    assert "Traceback" not in err and "Exception ignored" not in err, err[-3000:]
    assert done["verified"] is not None and done["verified"].returncode == 0, done["verified"]
    if phase == "compiling":
        assert not done["json"].exists() and done["out"] == ""
        return
    summary = json.loads(done["json"].read_text())
    task = "point_mass" if phase == REALTIME else "double_integrator"
    assert done["out"].count(f"task            {task}") == 1  # the summary, printed once
    if phase == "planning":
        assert (
            summary["interrupted"]
            # beyond the two warm-up chunks of at most 10 (a timed chunk ran): how far the
            # plan got in the half second before the signal depends on the machine's load
            and summary["iterations"] > 20
            and "(interrupted)" in done["out"]
        )
        assert "while planning" in lines[0]
    elif phase == "writing":
        assert (
            summary["iterations"] == 200
            and not summary["interrupted"]
            and "while writing" in lines[0]
        )
    else:
        assert summary["reason"].startswith("interrupted after") and summary["steps"] >= 1
        assert (
            len(summary["executed_qpos"]) == summary["steps"] + 1
            and "while running MPC" in lines[0]
        )


BAR_THEN_END = """
import sys
from tqdm import tqdm
from mjx_mppi.cli._interrupts import Interrupts
bar = tqdm(total=10, file=sys.stderr)  # open, as while the first chunk compiles
Interrupts._end("interrupted by SIGINT while compiling; no summary", 130)
"""


@pytest.mark.parametrize("bar", [True, False], ids=["bar open", "no bar"])
def test_the_one_line_starts_its_own_line_after_an_open_progress_bar(bar):
    code = BAR_THEN_END if bar else BAR_THEN_END.replace("bar = tqdm", "bar = None and tqdm")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 130, done.stderr
    lines = done.stderr.splitlines()
    assert lines[-1] == "mjx-mppi: interrupted by SIGINT while compiling; no summary", done.stderr
    assert ("0/10" in lines[-2]) if bar else len(lines) == 1, done.stderr
