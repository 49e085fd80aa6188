"""Deprecated: 0.1's flat module ``mjx_mppi.randomize`` (``mjx_mppi._compat``); each name warns."""

from mjx_mppi._compat import module_alias

__getattr__ = module_alias(
    "mjx_mppi.randomize",
    {
        "variant_models": "mjx_mppi.tasks._randomize:variant_models",
    },
)
