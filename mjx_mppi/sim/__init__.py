"""Batched MJX rollouts of a task: control sequences in; states, cost and feasibility out."""

from mjx_mppi._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "Rollout": "._rollout",
        "make_rollout": "._rollout",
        "VIOLATION_NAMES": "._rollout",
    },
)
