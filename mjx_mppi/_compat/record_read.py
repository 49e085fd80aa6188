"""Deprecated: 0.1's flat module ``mjx_mppi.record_read`` (``mjx_mppi._compat``); each name
warns."""

from mjx_mppi._compat import module_alias

__getattr__ = module_alias(
    "mjx_mppi.record_read",
    {
        "executed_path": "mjx_mppi.recording._read:executed_path",
        "read_summary": "mjx_mppi.recording._read:read_summary",
        "RecordingSummary": "mjx_mppi.recording._read:RecordingSummary",
    },
)
