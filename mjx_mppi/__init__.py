"""mjx_mppi: MPPI as preconditioned gradient descent on the free energy, rolled out with MJX.

The public names, each importable from here::

    from mjx_mppi import load_task, Planner, PlannerConfig, run_mpc, MpcConfig

Layers (each module imports only those above it; tests/test_architecture.py checks it):
errors -> validate -> config -> task (collision, model_check) -> task_file -> rollout -> families,
adaptive, update_rules, free_energy, step_size -> planner -> episode -> mjx_plant -> mpc -> record, cli.
The names are resolved on first use (PEP 562), so ``import mjx_mppi`` imports neither JAX
nor Rerun: the command line sets XLA's flags before JAX starts.
"""

from __future__ import annotations

import importlib

_PUBLIC = {
    "ConfigError": "errors", "TaskError": "errors", "HyperparameterError": "errors",
    "PlannerConfig": "config", "MpcConfig": "config", "STEP_SIZE_POLICIES": "config", "ALGORITHMS": "config",
    "Task": "task", "Trajectory": "task", "make_task": "task",
    "load_task": "task_file", "bundled_tasks": "task_file", "models_dir": "task_file",
    "Rollout": "rollout", "make_rollout": "rollout",
    "GaussianFamily": "families", "LogNormalMixtureFamily": "families", "AdaptiveGaussianFamily": "adaptive",
    "Planner": "planner",
    "PlannerState": "datatypes", "IterationInfo": "datatypes", "PlanChoice": "datatypes", "StepInfo": "datatypes",
    "PlanResult": "datatypes", "STATUS_NAMES": "datatypes",
    "MpcResult": "episode", "run_mpc": "mpc", "MjxFlagWarning": "model_check", "ModelWarning": "model_check",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name not in _PUBLIC:
        raise AttributeError(f"module 'mjx_mppi' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"mjx_mppi.{_PUBLIC[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
