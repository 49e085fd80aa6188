"""Columns held back and sent merged: one chunk per entity and timeline set per flush.

Every ``send_columns`` call becomes a chunk of its own in Rerun (the SDK's batcher merges only
``log`` calls), and a file sink keeps a few hundred bytes of metadata per chunk in memory until
it writes the file's footer: a recorded MPC episode sent about 21 chunks a step, and the
process grew with the recording (67 MB over 2000 steps; docs/BENCHMARKS.md). `ColumnBuffer`
takes ``send_columns`` calls, keeps their Arrow arrays, and on `send` concatenates the calls
of each entity (same timelines, same components) into one, in the order they came.

A `ColumnBuffer` stands in for the ``RecordingStream`` it wraps: every other attribute
(``log``, ``set_time``, ...) is the stream's own, unbuffered.
"""

from __future__ import annotations

from collections.abc import Iterable

import pyarrow as pa
import rerun as rr


class _Index:
    """A ready index column (Rerun's ``TimeColumnLike`` interface)."""

    def __init__(self, name: str, times: pa.Array) -> None:
        """The timeline ``name`` and its (rows,) values."""
        self._name, self._times = name, times

    def timeline_name(self) -> str:
        """The timeline's name."""
        return self._name

    def as_arrow_array(self) -> pa.Array:
        """The (rows,) index values."""
        return self._times


class _Column:
    """A ready, partitioned component column (Rerun's ``ComponentColumn`` interface)."""

    def __init__(self, descriptor, values: pa.Array) -> None:
        """The component's descriptor and its (rows,) list array."""
        self._descriptor, self._values = descriptor, values

    def component_descriptor(self):
        """The component's descriptor."""
        return self._descriptor

    def as_arrow_array(self) -> pa.Array:
        """One list of component values per row."""
        return self._values


class ColumnBuffer:
    """``send_columns`` held back until `send`; everything else passed to ``stream``."""

    def __init__(self, stream: rr.RecordingStream) -> None:
        """Wraps ``stream``, nothing held."""
        self._stream = stream
        self._held: dict[tuple, list] = {}
        self.held_bytes = 0

    def __getattr__(self, name: str):
        """The wrapped stream's attribute (``log``, ``set_time``, ...)."""
        return getattr(self._stream, name)

    def send_columns(self, entity_path: str, indexes: Iterable, columns: Iterable) -> None:
        """Holds one ``RecordingStream.send_columns`` call (same arguments) until `send`."""
        times = [(index.timeline_name(), index.as_arrow_array()) for index in indexes]
        values = [(column.component_descriptor(), column.as_arrow_array()) for column in columns]
        key = (
            entity_path,
            tuple(name for name, _ in times),
            tuple(descriptor for descriptor, _ in values),
        )
        self._held.setdefault(key, []).append([array for _, array in times + values])
        self.held_bytes += sum(array.nbytes for _, array in times + values)

    def send(self) -> None:
        """Sends what is held: per entity, timelines and components, the calls concatenated."""
        for (entity_path, timelines, descriptors), calls in self._held.items():
            merged = [
                pa.concat_arrays(arrays) if len(arrays) > 1 else arrays[0] for arrays in zip(*calls)
            ]
            self._stream.send_columns(
                entity_path,
                indexes=[_Index(name, array) for name, array in zip(timelines, merged)],
                columns=[
                    _Column(descriptor, array)
                    for descriptor, array in zip(descriptors, merged[len(timelines) :])
                ],
            )
        self._held.clear()
        self.held_bytes = 0
