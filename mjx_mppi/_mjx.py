"""The package's one import of ``mujoco.mjx``, with its import-time noise kept off stdout.

mujoco-mjx 3.17's ``mujoco.mjx.warp`` prints ``Failed to import warp: No module named 'warp'``
and ``Failed to import mujoco_warp: ...`` on stdout whenever warp-lang is absent (every
installation without the ``warp`` extra), before anything else the program prints; the
command line's stdout is its summary. `import_mjx` imports it with stdout captured: those lines
(an optional dependency that is not installed, which the Warp backend's own check reports when
it is asked for) are dropped, and any other line printed meanwhile goes to stderr, once, as
the import happens once. Every module of the package imports MJX through it (an architecture
test checks), so the first import in a process, whichever it is, is the quiet one. Nothing here
runs at import.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys

# What mujoco.mjx.warp prints when warp-lang (or MuJoCo Warp, which needs it) is not installed.
_ABSENT = re.compile(r"Failed to import (warp|mujoco_warp): No module named '(warp|mujoco_warp)\b")


def import_mjx():
    """``mujoco.mjx``, imported the first time with its stdout lines dropped (warp-lang absent)
    or sent to stderr (anything else)."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx
    for line in captured.getvalue().splitlines():
        if line.strip() and not _ABSENT.match(line):
            print(line, file=sys.stderr)
    return mjx
