"""The task protocol: what a planning problem is, whichever way it is written.

A task is five things (hydrax's ``Task``, judo's task classes): an MJCF ``model``, a
``horizon`` in control steps, a ``cost(traj, params)`` of a traced ``Trajectory`` returning a
scalar, a ``feasible(traj, params)`` returning a boolean scalar (the set C of the paper: a sample
outside it gets weight zero), and ``params``, the run-time parameters both read (targets,
weights, mocap poses: changed per episode or per step without recompiling). ``Task`` (built by
``make_task`` and ``load_task``) is this protocol plus what the built-in cost, bounds and
obstacles need.

A custom task is either

- a function: ``make_task("arm.xml", horizon=30, cost=my_cost, feasible=my_constraint)``, or
- a class (or any object) with those attributes: ``make_task(MyTask())`` reads ``model``,
  ``horizon``, ``cost`` and, where it has them, ``feasible``, ``params``, ``trace`` and any
  other ``make_task`` keyword (``qpos0``, ``control_bounds``, ``obstacle_geoms``, ...);
  keywords given to ``make_task`` beside it win.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from mjx_mppi._errors import TaskError
from mjx_mppi.tasks._checks import BOUND_VECTORS, COST_VECTORS


@runtime_checkable
class TaskDefinition(Protocol):
    """The least a custom task class defines (the module docstring lists the optional rest).

    model: an MJCF path or a compiled ``mujoco.MjModel``; horizon: T, control steps (>= 1);
    cost(traj, params): a JAX function of a ``Trajectory`` (and the run-time parameters)
    returning a real scalar, traced inside the rollout.
    """

    model: Any
    horizon: int

    def cost(self, traj, params) -> Any:
        """The scalar cost of one rolled-out trajectory (traceable)."""


def is_definition(value: Any) -> bool:
    """Whether ``make_task``'s first argument is a task definition rather than a model."""
    return not isinstance(value, (str, Path)) and hasattr(value, "model") and hasattr(value, "cost")


def definition_arguments(
    definition: Any, keywords: Mapping[str, Any], allowed: Mapping[str, Any]
) -> dict:
    """``make_task``'s arguments from a task definition: its attributes named as ``make_task``'s
    keywords (``allowed``: the keywords and their defaults), under ``keywords`` given beside it.
    ``TaskError`` naming the class when ``horizon`` (or ``horizon_seconds``) is missing."""
    kind = type(definition).__name__
    found = {}
    for name in allowed:
        if name in ("model", "source", "vectors"):
            continue
        value = inspect.getattr_static(definition, name, None)
        if value is None:
            continue
        found[name] = getattr(definition, name)  # bound methods for cost and feasible
    vectors = {
        name: getattr(definition, name)
        for name in COST_VECTORS + BOUND_VECTORS
        if hasattr(definition, name)
    }
    arguments = {**found, **vectors, **{k: v for k, v in keywords.items() if v is not None}}
    if arguments.get("horizon") is None and arguments.get("horizon_seconds") is None:
        raise TaskError(
            f"{kind}: a task definition needs a horizon (control steps) or horizon_seconds "
            "attribute"
        )
    arguments.setdefault("name", kind)
    arguments["source"] = (
        keywords.get("source") if keywords.get("source") not in (None, "make_task") else kind
    )
    return arguments
