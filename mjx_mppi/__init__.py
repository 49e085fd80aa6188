"""mjx_mppi: MPPI as preconditioned gradient descent on the free energy, rolled out with MJX.

The names a user needs are importable from here::

    from mjx_mppi import load_task, load_settings, Planner, MPPI, SamplingConfig, run_mpc, MpcConfig

and the rest from the subpackages, each a layer of the architecture (lowest first;
``tests/test_architecture.py`` holds the layering and checks it):

- ``mjx_mppi.tasks``: the problem: MJCF scene, start, cost, constraints (``make_task``,
  ``load_task``), cost terms, model checks, obstacle geometry, model randomisation;
- ``mjx_mppi.sim``: batched MJX rollouts of a task (``jit(vmap(scan(mjx.step)))``);
- ``mjx_mppi.core``: the paper's method: free energy, sampling families, the algorithms, step
  sizes from L_Sigma, spline knots and the ``Planner``;
- ``mjx_mppi.mpc``: the closed loop on a C MuJoCo or MJX plant (``run_mpc``);
- ``mjx_mppi.baselines``: the QP optimum and finite differences the paper compares with;
- ``mjx_mppi.recording``: Rerun recordings (needs the ``record`` extra);
- ``mjx_mppi.cli``: the ``mjx-mppi`` command.

Names are resolved on first use (PEP 562): ``import mjx_mppi`` imports neither JAX nor Rerun.
"""

from __future__ import annotations

from pathlib import Path

from mjx_mppi._lazy import lazy_exports

__version__ = "0.2.0"

# 0.1's flat modules that the README named (mjx_mppi.record, ...): warning aliases for one
# release, found here (mjx_mppi._compat).
__path__.append(str(Path(__file__).parent / "_compat"))

_public_getattr, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "ConfigError": "._errors",
        "TaskError": "._errors",
        "HyperparameterError": "._errors",
        "Task": ".tasks._task",
        "Trajectory": ".tasks._task",
        "make_task": ".tasks._task",
        "load_task": ".tasks._file",
        "bundled_tasks": ".tasks._file",
        "Planner": ".core._planner",
        "MPPI": ".core.algorithms._mppi",
        "CovarianceAdaptation": ".core.algorithms._cov_adapt",
        "CEM": ".core.algorithms._cem",
        "PredictiveSampling": ".core.algorithms._predictive",
        "SamplingConfig": ".core._config",
        "ExecutionConfig": ".core._config",
        "PlannerState": ".core._types",
        "IterationInfo": ".core._types",
        "PlanChoice": ".core._types",
        "StepInfo": ".core._types",
        "PlanResult": ".core._types",
        "MpcConfig": ".mpc._config",
        "MpcResult": ".mpc._episode",
        "run_mpc": ".mpc._loop",
        "AsyncPlanner": ".mpc._realtime",
        "Plan": ".core._plan",
        "Settings": "._settings",
        "load_settings": "._settings",
    },
)


def __getattr__(name: str):
    """A public name (``__all__``), or a 0.1 name that moved (a warning says where to)."""
    import importlib

    _compat = importlib.import_module("mjx_mppi._compat")
    if name in _compat.MOVED:
        return _compat.moved(name)
    if name == "PlannerConfig":  # deprecated: constructing one warns
        return _compat.PlannerConfig
    return _public_getattr(name)
