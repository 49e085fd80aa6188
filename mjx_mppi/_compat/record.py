"""Deprecated: 0.1's flat module ``mjx_mppi.record`` (``mjx_mppi._compat``); each name warns."""

from mjx_mppi._compat import module_alias

__getattr__ = module_alias(
    "mjx_mppi.record",
    {
        "Recorder": "mjx_mppi.recording._recorder:Recorder",
        "read_summary": "mjx_mppi.recording._read:read_summary",
        "RecordingSummary": "mjx_mppi.recording._read:RecordingSummary",
    },
)
