"""Deprecated: 0.1's flat module ``mjx_mppi.families`` (``mjx_mppi._compat``); each name warns."""

from mjx_mppi._compat import module_alias

__getattr__ = module_alias(
    "mjx_mppi.families",
    {
        "GaussianFamily": "mjx_mppi.core._families:GaussianFamily",
        "LogNormalMixtureFamily": "mjx_mppi.core._families:LogNormalMixtureFamily",
    },
)
