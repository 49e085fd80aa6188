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
    wall_times: tuple[float, ...] = ()
    """Sorted distinct values on the ``wall_time`` timeline (seconds; a real-time run's)."""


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
    timeline_values: dict[str, set] = {"iteration": set(), "mpc_step": set(), "wall_time": set()}
    for chunk in chunks:
        entity_paths.add(chunk.entity_path.lstrip("/"))
        batch = chunk.to_record_batch()
        for timeline, values in timeline_values.items():
            if timeline in chunk.timeline_names:
                column = batch.column(timeline)
                if timeline == "wall_time":  # a duration in nanoseconds
                    column = column.cast("int64")
                values.update(column.to_pylist())
    return RecordingSummary(
        entity_paths=frozenset(entity_paths),
        iterations=tuple(sorted(timeline_values["iteration"])),
        mpc_steps=tuple(sorted(timeline_values["mpc_step"])),
        num_blueprints=len(reader.blueprints()),
        wall_times=tuple(sorted(v / 1e9 for v in timeline_values["wall_time"])),
    )


def read_properties(path: str | Path) -> dict:
    """The recording properties a ``Recorder.log_properties`` call sent (name -> the JSON data:
    the command line's ``config``, ``versions`` and ``device``)."""
    import json

    found = {}
    for chunk in RrdReader(path).stream():
        name = chunk.entity_path.removeprefix("/__properties/")
        if name != chunk.entity_path and "json" in (batch := chunk.to_record_batch()).schema.names:
            for row in batch.column("json").to_pylist():
                found[name] = json.loads(row[0])
    return found


def executed_path(
    path: str | Path, mpc_step: int, entity: str = "mpc/executed"
) -> list[list[float]]:
    """The executed path an MPC recording shows at ``mpc_step``: the latest parts
    ``<entity>/part/<k>`` logged at or before it, joined (each part starts at the last point of
    the one before); ``entity`` is ``mpc/executed`` or ``mpc/executed/<kind>/<name>``."""
    prefix = f"/{entity}/part/"
    parts: dict[int, tuple[int, list]] = {}
    for chunk in RrdReader(path).stream():
        tail = chunk.entity_path.removeprefix(prefix)
        if tail == chunk.entity_path or "/" in tail or "mpc_step" not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        for step, strips in zip(
            batch.column("mpc_step").to_pylist(), batch.column("LineStrips3D:strips").to_pylist()
        ):
            if step <= mpc_step and strips and step >= parts.get(int(tail), (-1, None))[0]:
                parts[int(tail)] = (step, strips[0])
    joined: list[list[float]] = []
    for k in sorted(parts):
        joined += parts[k][1][1 if joined else 0 :]
    return joined
