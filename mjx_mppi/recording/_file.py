"""A recording's file, written by this process from what Rerun's file sink streams.

Rerun's ``FileSink``, on a write error (a full disk), logs two lines, stops writing, and every
later ``flush`` of the stream waits forever. So the sink writes into a FIFO (named pipe) in a
private temporary directory instead, and a relay thread here copies what arrives into the real
file with ``os.write``: a write error is kept (`FileRelay.error`) for the `Recorder` to raise
as `RecordingWriteError`, and the rest of the stream is read and dropped, so Rerun never blocks.
The file then ends where the disk did: an RRD stream without footer, which
``rerun rrd verify --check-footers false`` accepts. Where FIFOs do not exist (Windows), the
sink writes the file itself (`sink_path` is the file) and a full disk is not detected.

A path that is a directory, a FIFO or a device is refused (``outputs.check_file_kind``,
``ValueError``) before anything is opened. No rerun here: the relay moves bytes.
"""

from __future__ import annotations

import os
import select
import shutil
import struct
import tempfile
import threading
import time
from pathlib import Path

from mjx_mppi._outputs import check_file_kind


class RecordingWriteError(OSError):
    """The recording's file could not be written (e.g. the disk is full); what was written
    before stays readable."""


class FileRelay:
    """Copies the RRD stream written into `sink_path` to ``path``; `close` after the sink closed.

    Args:
      path: the ``.rrd`` file to write (created, or truncated); not a directory, FIFO or device.
    """

    def __init__(self, path: str | Path) -> None:
        """Creates ``path``, the FIFO and the relay thread (arguments: see the class)."""
        check_file_kind("Recorder path", path)
        self.path = Path(path)
        self.error: OSError | None = None
        self.written = 0
        self._out = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        if not hasattr(os, "mkfifo"):
            os.close(self._out)
            self.sink_path, self._thread = str(self.path), None
            return
        self._folder = tempfile.mkdtemp(prefix="mjx-mppi-recording-")
        self.sink_path = os.path.join(self._folder, "stream.rrd")
        os.mkfifo(self.sink_path, 0o600)
        # Our own writer end keeps the FIFO open (a read sees data or waits, never an early
        # end of file) until `close`, after the sink's own end has closed.
        self._read = os.open(self.sink_path, os.O_RDONLY | os.O_NONBLOCK)
        self._hold = os.open(self.sink_path, os.O_WRONLY | os.O_NONBLOCK)
        self._lock = threading.Lock()
        self._thread = threading.Thread(
            target=self._relay, name="mjx-mppi-recording-relay", daemon=True
        )
        self._thread.start()

    def _relay(self) -> None:
        """Reads the FIFO until its end of file, writing what it reads (dropping it after an
        error), through one buffer: a new bytes object per read made the process grow."""
        buffer = bytearray(1 << 20)
        while True:
            readable, _, _ = select.select([self._read], [], [], 0.5)
            if not readable:
                continue
            with self._lock:
                try:
                    count = os.readv(self._read, [buffer])
                except BlockingIOError:
                    continue
                if not count:
                    return
                self._write(memoryview(buffer)[:count])

    def _write(self, chunk) -> None:
        """Writes all of ``chunk`` (bytes-like; ``os.write`` may write part), unless an error
        happened."""
        view = memoryview(chunk)
        while view and self.error is None:
            try:
                count = os.write(self._out, view)
            except OSError as exc:
                self.error = exc
                return
            self.written += count
            view = view[count:]

    def drain(self, timeout: float = 10.0) -> None:
        """Waits until everything in the FIFO has been written (or dropped), at most ``timeout``
        s."""
        if self._thread is None:
            return
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if _pending_bytes(self._read) == 0:
                    return
            time.sleep(0.001)

    def close(self, timeout: float = 10.0) -> None:
        """After the sink has closed its end: writes the rest, closes the file, removes the FIFO."""
        if self._thread is None:
            return
        os.close(self._hold)
        self._thread.join(timeout)
        if not self._thread.is_alive():
            os.close(self._read)
            os.close(self._out)
            shutil.rmtree(self._folder, ignore_errors=True)
        self._thread = None


def _pending_bytes(fd: int) -> int:
    """Bytes waiting to be read in the pipe ``fd`` (``FIONREAD``; POSIX, as FIFOs are)."""
    import fcntl
    import termios

    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
