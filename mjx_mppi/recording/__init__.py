"""Rerun recordings of plans and episodes, and reading them back (needs the ``record`` extra)."""

from mjx_mppi._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "Recorder": "._recorder",
        "RecordingWriteError": "._file",
        "read_summary": "._read",
        "read_properties": "._read",
        "RecordingSummary": "._read",
        "executed_path": "._read",
    },
    requires=("rerun", "record"),
)
