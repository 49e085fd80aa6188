"""Reading a recording back: which entities and timeline values an ``.rrd`` file holds.

Rerun's own reader (``rerun.chunk.RrdReader``) does the reading; a file without footer (its
writer was killed) is scanned whole.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from rerun.chunk import RrdReader


class RecordingSummary(NamedTuple):
    """What a recording holds, as read back by `read_summary`."""

    entity_paths: frozenset[str]
    """Every entity path with data, without the leading ``/`` (Rerun's ``__properties`` too)."""
    iterations: tuple[int, ...]
    """Sorted distinct values on the ``iteration`` timeline."""
    mpc_steps: tuple[int, ...]
    """Sorted distinct values on the ``mpc_step`` timeline."""
    num_blueprints: int
    """Number of blueprint stores in the file (1 for a `Recorder` file)."""


def read_summary(path: str | Path) -> RecordingSummary:
    """Reads back which entities and timeline values a recording holds.

    Reads a file without footer (its writer was killed) by scanning it whole. A kill in the
    middle of a write also leaves a partial last message, which Rerun's Python reader rejects;
    ``rerun rrd merge --continue-on-error KILLED.rrd -o REPAIRED.rrd`` copies every whole one.
    """
    reader = RrdReader(path)
    try:
        chunks = reader.stream()
    except RuntimeError as error:
        raise RuntimeError(
            f"{error}. If the writer was killed mid-write, repair the file with "
            f"`rerun rrd merge --continue-on-error {path} -o REPAIRED.rrd` and read that."
        ) from error
    entity_paths: set[str] = set()
    timeline_values: dict[str, set[int]] = {"iteration": set(), "mpc_step": set()}
    for chunk in chunks:
        entity_paths.add(chunk.entity_path.lstrip("/"))
        batch = chunk.to_record_batch()
        for timeline, values in timeline_values.items():
            if timeline in chunk.timeline_names:
                values.update(batch.column(timeline).to_pylist())
    return RecordingSummary(
        entity_paths=frozenset(entity_paths),
        iterations=tuple(sorted(timeline_values["iteration"])),
        mpc_steps=tuple(sorted(timeline_values["mpc_step"])),
        num_blueprints=len(reader.blueprints()),
    )
