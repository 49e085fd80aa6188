"""Deprecated: 0.1's flat module ``mjx_mppi.model_check`` (``mjx_mppi._compat``); each name
warns."""

from mjx_mppi._compat import module_alias

__getattr__ = module_alias(
    "mjx_mppi.model_check",
    {
        "WARP_SIMULATES": "mjx_mppi.tasks._model_check:WARP_SIMULATES",
        "ModelWarning": "mjx_mppi.tasks._model_check:ModelWarning",
        "MjxFlagWarning": "mjx_mppi.tasks._model_check:MjxFlagWarning",
    },
)
