"""Output paths of the command line: checked without creating anything, then written safely.

A run writes at most two files, a Rerun recording (``--record``) and a JSON summary
(``--json``). Before anything is created, `check_targets` refuses, with one line naming the
option and the fix:

- a directory, a FIFO, a device or a socket (decided by ``os.stat``, never by opening it:
  opening a FIFO blocks until someone reads it);
- a missing directory, a file name the file system cannot hold (over 255 bytes);
- an output that is one of the run's inputs (the task file, its MJCF, files the MJCF includes
  or loads), ``--force`` or not;
- two outputs that are the same file (``--record x --json x``: the recording would be lost);
- an existing non-empty file that is not ours, unless ``--force``: for ``--record`` a
  complete recording of this tool (`is_recording`: header, application id, footer), for
  ``--json`` a summary of mjx-mppi (a JSON object whose ``schema`` is `SCHEMA`, or, written
  before that key existed, one with ``task`` and ``plan_choice``).

Once the task is validated, `probe_directory` creates and deletes a temporary file beside each
output: a write probe, since
permission bits say nothing for root or read-only mounts. `write_atomic` writes a file through
a temporary file in the same directory and ``os.replace``, so a reader (or a full disk) never
sees half a summary. Nothing here imports JAX.
"""

from __future__ import annotations

import errno
import json
import os
import stat
import tempfile
import xml.etree.ElementTree as ElementTree
from collections.abc import Iterable, Mapping
from pathlib import Path

from mjx_mppi._errors import ConfigError

SCHEMA = "mjx_mppi.summary/1"
"""The ``schema`` value of the JSON summaries the command line writes."""

RRD_MAGIC = b"RRF2"
"""The first four bytes of a Rerun ``.rrd`` file of the format rerun-sdk 0.41 writes."""

RRD_FOOTER = b"RRF2FOOT"
"""What a finished ``.rrd`` file of that format ends with (before a 4-byte footer version):
a recording cut short (a killed run, a full disk) has no footer."""

APPLICATION_ID = "mjx_mppi"
"""The Rerun application id of the recordings this tool writes (``Recorder``'s default)."""

# A JSON file larger than this is not read to decide whether it is ours (it is not).
_MAX_JSON_BYTES = 256 * 2**20


class OutputError(ConfigError):
    """An output path that cannot or must not be written (the CLI exits with status 2)."""


def _kind(mode: int) -> str | None:
    """``"a directory"``, ``"a FIFO"``, ... for a file that is not regular; None for a regular
    one."""
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return None if stat.S_ISREG(mode) else "not a regular file"


def path_kind(path) -> str:
    """What ``path`` is, by ``os.stat`` (never opened): ``"a regular file"``, ``"missing"``,
    ``"a directory"``, ``"a FIFO (named pipe)"``, a device, ``"a symbolic link loop"``, ``"too
    long (...)"`` or ``"not readable (...)"``, for one-line messages about input files."""
    try:
        return _kind(os.stat(path).st_mode) or "a regular file"
    except (FileNotFoundError, NotADirectoryError):
        return "missing"
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:
            longest = max((len(part.encode()) for part in Path(path).parts), default=0)
            kind = f"too long (a name of {longest} bytes; the file system holds 255)"
        elif exc.errno == errno.ELOOP:
            kind = "a symbolic link loop"
        else:
            kind = f"not readable ({exc.strerror})"
        return kind


def shorten(path, limit: int = 80) -> str:
    """``path`` as text, its middle elided beyond ``limit`` characters (for one-line messages)."""
    text = str(path)
    return text if len(text) <= limit else f"{text[: limit // 2]}...{text[-limit // 2 :]}"


def _refuse_kind(option: str, given, mode: int) -> None:
    """``OutputError`` for a directory, FIFO, device or socket (``mode``: its ``st_mode``)."""
    kind = _kind(mode)
    if kind == "a directory":
        raise OutputError(
            f"{option} {given}: is a directory; give a file path such as {Path(given) / 'run.rrd'}"
        )
    if kind is not None:
        raise OutputError(
            f"{option} {given}: is {kind}, not a regular file; give the path of a file to write"
        )


def check_file_kind(name: str, path) -> None:
    """``OutputError`` unless ``path`` is a regular file or does not exist yet, decided by
    ``os.stat`` (opening a FIFO to write would block until someone reads it)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"{name} {path}: {exc.strerror}; choose another path") from None
    _refuse_kind(name, path, mode)


def is_recording(path: Path) -> bool:
    """Whether the regular file ``path`` is a complete recording written by this tool: the
    RRD stream header, this tool's application id in the stream's first message (its store
    info, never compressed) and the footer at its end. Four bytes that happen to read ``RRF2``
    are not enough; a recording without footer (cut short) is not replaced without --force."""
    size = os.stat(path).st_size
    if size < 64:
        return False
    with open(path, "rb") as f:
        head = f.read(4096)
        f.seek(size - 16)
        tail = f.read(16)
    return (
        head.startswith(RRD_MAGIC) and APPLICATION_ID.encode() in head[12:] and RRD_FOOTER in tail
    )


def is_summary(path: Path) -> bool:
    """Whether the regular file ``path`` is a JSON summary written by mjx-mppi."""
    if path.stat().st_size > _MAX_JSON_BYTES:
        return False
    try:
        data = json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError):
        return False
    return isinstance(data, dict) and (
        data.get("schema") == SCHEMA or {"task", "plan_choice"} <= data.keys()
    )


_OURS = {
    "--record": (is_recording, "a Rerun recording of mjx-mppi"),
    "--json": (is_summary, "a JSON summary of mjx-mppi"),
}


def _check_target(option: str, given: str, inputs: Mapping[tuple, Path], force: bool) -> Path:
    """The file ``given`` resolves to (symbolic links followed), refused unless it may be
    written."""
    try:
        path = Path(os.path.realpath(given))
        info = os.stat(path)
    except FileNotFoundError:
        info = None
    except OSError as exc:
        hint = (
            "use a shorter file name" if exc.errno == 36 else "choose another path"
        )  # ENAMETOOLONG
        raise OutputError(f"{option} {given}: {exc.strerror}; {hint}") from None
    if info is None:
        parent = path.parent
        if not parent.is_dir():
            raise OutputError(
                f"{option} {given}: directory {str(parent)!r} does not exist; create it first"
            )
        return path
    if (info.st_dev, info.st_ino) in inputs:
        raise OutputError(
            f"{option} {given}: is an input of this run ({inputs[info.st_dev, info.st_ino]}); "
            "writing "
            "there would destroy it; choose another path"
        )
    _refuse_kind(option, given, info.st_mode)
    recognise, ours = _OURS[option]
    if info.st_size and not force:
        try:
            mine = recognise(path)
        except OSError as exc:
            raise OutputError(
                f"{option} {given}: cannot be read ({exc.strerror}); choose another path"
            ) from None
        if not mine:
            raise OutputError(
                f"{option} {given}: exists and is not {ours}; choose another path, or pass --force "
                "to replace it"
            )
    return path


def check_targets(
    outputs: Mapping[str, str | None], inputs: Iterable[Path] = (), *, force: bool = False
) -> dict[str, Path | None]:
    """``{option: path}`` checked (module docstring) and resolved; ``OutputError`` naming the
    option otherwise. ``outputs`` maps ``--record`` / ``--json`` to the path given (or None);
    ``inputs`` are the files the run reads."""
    inputs = {_identity(Path(p))[1:]: Path(p) for p in inputs if _identity(Path(p))[0] == "inode"}
    targets = {
        option: None if given is None else _check_target(option, given, inputs, force)
        for option, given in outputs.items()
    }
    seen: dict[tuple, str] = {}
    for option, path in targets.items():
        if path is None:
            continue
        key = _identity(path)
        if key in seen:
            raise OutputError(
                f"{option} {outputs[option]}: is also the {seen[key]} file; give each output its "
                "own path"
            )
        seen[key] = option
    return targets


def _identity(path: Path) -> tuple:
    """("inode", device, inode) of an existing file, else ("path", its resolved path): two
    names of one file match."""
    try:
        info = os.stat(path)
    except OSError:
        return ("path", os.path.realpath(path))
    return ("inode", info.st_dev, info.st_ino)


def mjcf_files(model: Path) -> list[Path]:
    """``model`` and the files it names (``<include file>``, meshes, textures, height fields,
    skins), resolved against its directory and the compiler's ``meshdir``/``texturedir``/
    ``assetdir``; included files are followed. Those that exist (a superset is harmless)."""
    found, queue = [], [Path(model)]
    while queue and len(found) < 10_000:
        current = queue.pop()
        if current in found or path_kind(current) != "a regular file":
            continue
        found.append(current)
        try:
            root = ElementTree.parse(current).getroot()
        except (ElementTree.ParseError, OSError):
            continue
        base = Path(model).parent
        folders = [base] + [
            base / c.get(d)
            for c in root.iter("compiler")
            for d in ("meshdir", "texturedir", "assetdir")
            if c.get(d)
        ]
        for element in root.iter():
            name = element.get("file")
            if name:
                queue += [folder / name for folder in folders]
    return found


def probe_directory(option: str, path: Path) -> None:
    """``OutputError`` unless a file can be created beside ``path`` (and ``path`` itself, if it
    exists, written); the probe is deleted at once."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".mjx-mppi-probe-", dir=path.parent)
        os.close(fd)
        os.unlink(probe)
        if path.exists() and not os.access(path, os.W_OK):
            raise PermissionError(13, "Permission denied")
    except OSError as exc:
        raise OutputError(
            f"{option} {path}: not writable ({exc.strerror}); choose a path in a writable directory"
        ) from None


def write_atomic(option: str, path: Path, text: str) -> None:
    """Writes ``text`` to ``path`` through a temporary file beside it and ``os.replace``: the
    file is either the old one or the whole new one. ``OutputError`` (the temporary removed)
    when it cannot be written, e.g. a full disk."""
    mode = stat.S_IMODE(os.stat(path).st_mode) if path.exists() else 0o666 & ~_umask()
    temporary = None
    try:
        fd, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            os.fchmod(f.fileno(), mode)
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except OSError as exc:
        if temporary is not None:
            Path(temporary).unlink(missing_ok=True)
        raise OutputError(
            f"{option} {path}: could not be written ({exc.strerror}); free some space or "
            "choose another path"
        ) from None


def _umask() -> int:
    """The process's umask (read by setting it, then restored)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
