"""The closed loop: plan, apply the first control to a C MuJoCo or MJX plant, warm-start.

Its main names (``run_mpc``, ``MpcConfig``, ``MpcResult``, ``AsyncPlanner``) are exported from
``mjx_mppi``; this package adds what a real-time episode reports (``Replan``,
``RealtimeStats``).
"""

from mjx_mppi._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "Replan": "._realtime",
        "RealtimeStats": "._realtime",
    },
)
