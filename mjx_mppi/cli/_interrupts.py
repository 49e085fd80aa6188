"""SIGINT and SIGTERM for the command line: the run ends within a second or two, keeping what it
has.

Python runs a signal handler only between bytecodes of the main thread. A handler that raises
``KeyboardInterrupt`` (Python's default) therefore waits out an XLA compilation (tens of
seconds in C++), and its exception can land where it is swallowed: in a garbage-collection
callback of XLA ("Exception ignored in: _xla_gc_callback", a traceback, and the run goes on)
or in one of JAX's bare ``except:`` clauses. Ctrl-C during compilation was lost in 3 of 6
tries. The handler here raises nothing; `Interrupts`:

- remembers the signal; the command calls `check` where stopping is safe (between phases,
  after each plan chunk and MPC step), which raises `Interrupted` (a ``KeyboardInterrupt``),
  and the command's loops keep what ran (the plan's finished chunks, the MPC steps done);
- wakes a watchdog thread through ``signal.set_wakeup_fd``, which the C-level handler writes
  to at once even while the main thread is in native code; if the command has not taken the
  interruption up (`check` raising, or `taken`) within ``grace`` seconds (a compilation, a
  long compiled call), the watchdog runs the phase's ``on_stuck`` (closing the recording,
  bounded), prints one line and ends the process with ``os._exit`` and the exit status; once
  taken up, the command has ``finish`` seconds to write its summary and files;
- in the ``writing`` phase (the summary printed, files being written) `check` raises
  nothing: the files are finished first, then the command exits with the interrupted status;
- ends the process at once on a second signal.

Exit statuses follow the shell's 128 + signal number: 130 for SIGINT, 143 for SIGTERM. A
SIGINT ignored when the process started (``nohup``, a background job) stays ignored.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
from collections.abc import Callable

EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        """The interruption by signal ``signum``."""
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class Interrupts:
    """The command's signal handlers and watchdog, installed in a ``with`` block (main thread only).

    Args:
      grace: seconds the command has to take an interruption up before the watchdog ends the
      process.
      finish: seconds the command then has to finish (summary, files) before the same.
    """

    def __init__(self, grace: float = 1.0, finish: float = 10.0) -> None:
        """Nothing installed yet (arguments: see the class)."""
        self.grace, self.finish = grace, finish
        self.signum: int | None = None
        self.phase = "starting"
        self.signal_phase = ""  # the phase the signal arrived in
        self._on_stuck: Callable[[], None] | None = None
        self._taken, self._done = threading.Event(), threading.Event()
        self._previous: dict[int, object] = {}
        self._wakeup = None

    def __enter__(self) -> Interrupts:
        """Installs the handlers, the wakeup file descriptor and the watchdog."""
        if threading.current_thread() is not threading.main_thread():
            return self
        for signum in EXIT_STATUS:
            if signal.getsignal(signum) is not signal.SIG_IGN:
                self._previous[signum] = signal.signal(signum, self._handle)
        reader, writer = socket.socketpair()
        writer.setblocking(False)
        self._wakeup = (
            reader,
            writer,
            signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False),
        )
        threading.Thread(
            target=self._watch, args=(reader,), name="mjx-mppi-interrupts", daemon=True
        ).start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Restores the previous handlers and stops the watchdog."""
        self._done.set()
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        if self._wakeup is not None:
            reader, writer, previous = self._wakeup
            signal.set_wakeup_fd(previous)
            writer.send(b"\0")  # wakes the watchdog, which sees _done and returns
            writer.close()

    @property
    def exit_status(self) -> int:
        """130 (SIGINT) or 143 (SIGTERM) once interrupted, else 0."""
        return 0 if self.signum is None else EXIT_STATUS[self.signum]

    def describe(self) -> str:
        """``interrupted by SIGINT while planning`` (the signal and the phase it arrived in)."""
        name = "a signal" if self.signum is None else signal.Signals(self.signum).name
        return f"interrupted by {name} while {self.signal_phase or self.phase}"

    def set_phase(self, phase: str, on_stuck: Callable[[], None] | None = None) -> None:
        """Enters ``phase`` ("compiling", "planning", "running MPC", "writing"); ``on_stuck`` is
        what the watchdog does before ending a process stuck in it (e.g. close the recording)."""
        self.phase, self._on_stuck = phase, on_stuck
        if phase == "writing" and self.signum is not None:
            self._taken.set()

    def check(self) -> None:
        """Raises `Interrupted` if a signal arrived (except while writing)."""
        if self.signum is not None and self.phase != "writing":
            # the main thread answered, at a point where the command keeps what ran
            self._taken.set()
            raise Interrupted(self.signum)

    def taken(self) -> None:
        """The command holds the interruption and is finishing: the watchdog waits ``finish`` s."""
        self._taken.set()

    def _handle(self, signum: int, frame) -> None:
        """The Python-level handler, in the main thread between bytecodes: it only records
        (an exception raised here could land in a callback that swallows it)."""
        if self.signum is not None:
            self._end(
                f"second {signal.Signals(signum).name} while {self.phase}: stopped at once",
                EXIT_STATUS[signum],
            )
        self.signum, self.signal_phase = signum, self.phase
        if self.phase == "writing":
            self._taken.set()

    def _watch(self, reader: socket.socket) -> None:
        """The watchdog: waits for a signal byte, then gives the main thread ``grace`` s."""
        while not self._done.is_set():
            received = reader.recv(64)
            if self._done.is_set() or not received:
                return
            signums = [s for s in received if s in EXIT_STATUS]
            if signums:
                break
        else:
            return
        signum = signums[0]
        if self._taken.wait(self.grace) or self._done.is_set():
            if self._done.wait(self.finish):
                return
            self._end(
                f"interrupted by {signal.Signals(signum).name}; the run did not finish writing "
                "within "
                f"{self.finish:g} s: stopped",
                EXIT_STATUS[signum],
            )
        self._stuck(signum)

    def _stuck(self, signum: int) -> None:
        """The main thread did not answer (native code): ``on_stuck``, bounded, then the end."""
        on_stuck = self._on_stuck
        if on_stuck is not None:
            worker = threading.Thread(target=on_stuck, daemon=True)
            worker.start()
            worker.join(self.grace)
        self._end(
            f"interrupted by {signal.Signals(signum).name} while {self.phase}; no summary (the run "
            "was in "
            "compiled code)" + ("; the recording is closed" if on_stuck is not None else ""),
            EXIT_STATUS[signum],
        )

    @staticmethod
    def _end(message: str, status: int) -> None:
        """One line on stderr, then ``os._exit(status)`` (no cleanup can hang it). The line
        starts on a line of its own: a progress bar still open (tqdm, stuck in compiled code)
        ends its line without a newline."""
        try:
            sys.stdout.flush()
            print(
                ("\n" if _progress_bar_open() else "") + f"mjx-mppi: {message}",
                file=sys.stderr,
                flush=True,
            )
        finally:
            os._exit(status)


def _progress_bar_open() -> bool:
    """Whether a tqdm bar that prints is open (tqdm not imported: no). Reads tqdm's registry of
    open bars without its lock, which a stuck main thread may hold."""
    bars = getattr(getattr(sys.modules.get("tqdm"), "tqdm", None), "_instances", None)
    try:
        return any(not getattr(bar, "disable", True) for bar in list(bars or ()))
    except Exception:  # noqa: BLE001 - a registry changing under us: print the line as it is
        return False
