"""The algorithms by name: what ``[planner] algorithm`` and ``--algorithm`` choose from.

The built-in rules are listed by module, one line each, and imported on first use, so the
command line can list the names without importing JAX. ``register_algorithm`` adds a rule
defined elsewhere (a subclass of ``mjx_mppi.core.Algorithm`` with a ``name``).
``planner_configs`` routes flat option names (a task file's ``[planner]`` table, the command
line's flags) to the algorithm and the two configs; ``flat_options`` is its inverse.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core._config import (
    EXECUTION_OPTIONS,
    SAMPLING_OPTIONS,
    ExecutionConfig,
    SamplingConfig,
)
from mjx_mppi.core.algorithms._base import check_step_policy

_BUILTIN = {
    "mppi": "mjx_mppi.core.algorithms._mppi:MPPI",
    "cov-adapt": "mjx_mppi.core.algorithms._cov_adapt:CovarianceAdaptation",
    "cem": "mjx_mppi.core.algorithms._cem:CEM",
    "predictive": "mjx_mppi.core.algorithms._predictive:PredictiveSampling",
}
_registered: dict[str, type] = {}


def algorithm_names() -> tuple[str, ...]:
    """Every algorithm's name: the built-in ones, then those registered."""
    return (*_BUILTIN, *(n for n in _registered if n not in _BUILTIN))


def algorithm_class(name) -> type:
    """The algorithm class called ``name`` (``HyperparameterError`` naming the choices)."""
    if name in _registered:
        return _registered[name]
    if not isinstance(name, str) or name not in _BUILTIN:
        raise HyperparameterError(
            f"algorithm must be one of {list(algorithm_names())}, got {name!r}"
        )
    module, _, attribute = _BUILTIN[name].partition(":")
    return getattr(importlib.import_module(module), attribute)


def register_algorithm(cls: type) -> type:
    """Make ``cls`` (an ``Algorithm`` subclass whose ``name`` no other rule has) choosable by
    name in task files and ``planner_configs``; returns it, so it serves as a class decorator."""
    from mjx_mppi.core.algorithms._base import Algorithm

    if not (isinstance(cls, type) and issubclass(cls, Algorithm)) or cls.name == Algorithm.name:
        raise HyperparameterError(
            f"register_algorithm needs a subclass of Algorithm with its own name, got {cls!r}"
        )
    if cls.name in _BUILTIN or _registered.get(cls.name, cls) is not cls:
        raise HyperparameterError(
            f"an algorithm called {cls.name!r} exists already; give the rule another name"
        )
    _registered[cls.name] = cls
    return cls


def planner_configs(values: Mapping[str, Any]) -> tuple[Any, SamplingConfig, ExecutionConfig]:
    """``(algorithm, SamplingConfig, ExecutionConfig)`` from flat option names (a task file's
    ``[planner]`` table, the command line's flags): ``algorithm`` names the update rule
    (default ``"mppi"``), each other option goes to the config that owns it. An option no config
    has, or one that belongs to another algorithm, is a ``HyperparameterError`` naming it.
    ``step_size`` names a policy every rule has (``Algorithm.step_size_policies``): for a rule
    without the option it is accepted when it names the rule's own (the unit step)."""
    values = dict(values)
    rule = algorithm_class(values.pop("algorithm", "mppi"))
    own = rule.option_names()
    algorithm, sampling, execution = {}, {}, {}
    for key, value in values.items():
        if key in own:
            algorithm[key] = value
        elif key == "step_size":
            check_step_policy(rule, value)
        elif key in SAMPLING_OPTIONS:
            sampling[key] = value
        elif key in EXECUTION_OPTIONS:
            execution[key] = value
        else:
            raise _misplaced(key, rule)
    return rule(**algorithm), SamplingConfig(**sampling), ExecutionConfig(**execution)


def _misplaced(key: str, rule) -> HyperparameterError:
    """The error for option ``key`` that the algorithm class ``rule`` and the configs lack."""
    owners = [name for name in algorithm_names() if key in algorithm_class(name).option_names()]
    if owners:
        which = " or ".join(repr(name) for name in owners)
        return HyperparameterError(
            f"{key} applies to algorithm {which} only, not {rule.name!r}; drop it or set the "
            "algorithm"
        )
    options = sorted({*rule.option_names(), *SAMPLING_OPTIONS, *EXECUTION_OPTIONS, "algorithm"})
    return HyperparameterError(f"unknown planner option {key!r}; options are {options}")


def flat_options(algorithm, sampling: SamplingConfig, execution: ExecutionConfig) -> dict[str, Any]:
    """The three configs as one flat mapping of option names (``planner_configs``' inverse)."""
    return {
        "algorithm": algorithm.name,
        **algorithm.options(),
        **dataclasses.asdict(sampling),
        **dataclasses.asdict(execution),
    }
