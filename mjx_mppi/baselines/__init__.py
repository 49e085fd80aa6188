"""The paper's baselines: the LQR problem's exact QP (CVXPY, the ``qp`` extra) and finite
differences with projection onto the feasible set."""

from mjx_mppi._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "LqrQp": "._baselines",
        "lqr_qp": "._baselines",
        "solve_qp": "._baselines",
        "state_responses": "._baselines",
        "FeasibleSetProjection": "._baselines",
        "finite_difference_descent": "._baselines",
    },
)
