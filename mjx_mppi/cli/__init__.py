"""The ``mjx-mppi`` command (``mjx-mppi plan | mpc | tasks``; ``python -m mjx_mppi.cli``)."""

from mjx_mppi._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {"main": "._main", "console_main": "._main"})
