"""The update rules (``MPPI``, ``CovarianceAdaptation``, ``CEM``, ``PredictiveSampling``: exported
from ``mjx_mppi``; ``Algorithm`` and ``register_algorithm``: from ``mjx_mppi.core``), one module
each, listed by name in ``_registry.py``."""
