"""The paper's method: free energy, sampling families, update rules, step sizes, spline knots.

``mjx_mppi`` exports the ``Planner``, the four algorithms and the configs; this package adds
the pieces to build new ones: ``Algorithm`` (subclass it, then ``register_algorithm``), the
sampling families, the free-energy estimates, the step-size rules and the spline map.
"""

from mjx_mppi._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "Algorithm": ".algorithms._base",
        "Batch": ".algorithms._base",
        "RuleStep": ".algorithms._base",
        "register_algorithm": ".algorithms._registry",
        "algorithm_names": ".algorithms._registry",
        "GaussianFamily": "._families",
        "LogNormalMixtureFamily": "._families",
        "DiagonalGaussianFamily": "._learned_sigma",
        "log_weights": "._free_energy",
        "free_energy": "._free_energy",
        "normalized_weights": "._free_energy",
        "effective_sample_size": "._free_energy",
        "gradient": "._free_energy",
        "preconditioned_norm": "._free_energy",
        "tilted_covariance": "._free_energy",
        "lipschitz_constant": "._step_size",
        "diameter_lipschitz_bound": "._step_size",
        "curvature_estimate": "._step_size",
        "ControlMap": "._splines",
        "IterationBudget": "._deadline",
        "Hyperparams": "._types",
        "iteration_info": "._types",
        "STATUS_NAMES": "._types",
        "STEP_SIZE_POLICIES": "._config",
        "FAMILIES": "._config",
    },
)
