"""How to plan a task and run it in closed loop: a task file's ``[planner]`` and ``[mpc]`` tables.

A task (``load_task``) is the problem: the scene, the start, the cost and the constraints. How
to solve it is the application's choice: the algorithm with its hyperparameters, what to
sample, how to execute (the planner's three configs, ``mjx_mppi.core._config``) and the
closed-loop options (``MpcConfig``). A task file may propose them: its ``[planner]`` table (and
``[controls] spline``/``knots``) and its ``[mpc]`` table, whose keys are the configs' field
names (``planner_configs`` of ``mjx_mppi.core.algorithms._registry`` routes them).
``load_settings`` reads them into ``Settings``; the command line applies its flags on top with
``Settings.replace``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError, TaskError
from mjx_mppi.core._config import ExecutionConfig, SamplingConfig
from mjx_mppi.core.algorithms import _registry as registry
from mjx_mppi.core.algorithms._base import Algorithm
from mjx_mppi.core.algorithms._mppi import MPPI
from mjx_mppi.core.algorithms._registry import flat_options, planner_configs
from mjx_mppi.mpc._config import MpcConfig
from mjx_mppi.tasks._file import read_task_file

MPC_OPTIONS = tuple(f.name for f in dataclasses.fields(MpcConfig))
_GOAL_KEYS = {"site": "goal_site", "body": "goal_body", "qpos": "goal_coordinates"}


def planner_option_names() -> tuple[str, ...]:
    """Every name a ``[planner]`` table may hold: the algorithm, each registered algorithm's
    hyperparameters and the sampling and execution options."""
    from mjx_mppi.core._config import EXECUTION_OPTIONS, SAMPLING_OPTIONS

    own = {
        name
        for rule in registry.algorithm_names()
        for name in registry.algorithm_class(rule).option_names()
    }
    return tuple(sorted({"algorithm", *own, *SAMPLING_OPTIONS, *EXECUTION_OPTIONS}))


@dataclasses.dataclass(frozen=True)
class Settings:
    """The planner's three configs and the closed loop's, as a task file or the command line
    gives them (defaults: the paper's ``MPPI()`` and the configs' own defaults)."""

    algorithm: Algorithm = dataclasses.field(default_factory=MPPI)
    sampling: SamplingConfig = dataclasses.field(default_factory=SamplingConfig)
    execution: ExecutionConfig = dataclasses.field(default_factory=ExecutionConfig)
    mpc: MpcConfig = dataclasses.field(default_factory=MpcConfig)

    def planner_configs(self) -> tuple:
        """``(algorithm, sampling, execution)``: what ``Planner(task, settings)`` unpacks."""
        return self.algorithm, self.sampling, self.execution

    def planner_options(self) -> dict[str, Any]:
        """The planner's configs as one flat mapping of ``[planner]`` names."""
        return flat_options(self.algorithm, self.sampling, self.execution)

    def replace(self, **options: Any) -> Settings:
        """These settings with ``options`` (``[planner]`` and ``[mpc]`` names; None keeps a value)
        replaced, validated (``HyperparameterError`` naming the option). Changing the algorithm
        drops the hyperparameters of the old one that the new one lacks while they hold the old
        rule's defaults; one set otherwise (a file's ``step_size = "lipschitz"`` under
        ``algorithm="cem"``) is an error, as is an option given here that the chosen algorithm
        lacks."""
        given = {k: v for k, v in options.items() if v is not None}
        mpc = {k: given.pop(k) for k in list(given) if k in MPC_OPTIONS}
        planner = self.planner_options()
        if given.get("algorithm", planner["algorithm"]) != planner["algorithm"]:
            planner = _without_old_options(self.algorithm, given["algorithm"], planner)
        algorithm, sampling, execution = planner_configs({**planner, **given})
        return Settings(algorithm, sampling, execution, dataclasses.replace(self.mpc, **mpc))

    def planner(self, task, **kwargs):
        """``Planner(task, algorithm, sampling, execution, **kwargs)`` with these settings."""
        from mjx_mppi.core._planner import Planner

        return Planner(task, self.algorithm, self.sampling, self.execution, **kwargs)


def _without_old_options(old: Algorithm, new_name: Any, planner: dict[str, Any]) -> dict[str, Any]:
    """``planner`` without ``old``'s hyperparameters that algorithm ``new_name`` lacks; one of
    them set away from ``old``'s default is a ``HyperparameterError``."""
    new_class = registry.algorithm_class(new_name)  # HyperparameterError for an unknown name
    # step_size stays: every rule has a policy, and planner_configs judges it for the new one.
    dropped = set(old.option_names()) - set(new_class.option_names()) - {"step_size"}
    defaults = type(old)()
    for name in sorted(dropped):
        value, default = planner[name], getattr(defaults, name)
        if not _same(value, default):
            raise HyperparameterError(
                f"{name}={value!r} does not apply to algorithm={new_name!r} (it is an option of "
                f"algorithm={old.name!r}); drop it from the task file's [planner] table or keep "
                f"algorithm={old.name!r}"
            )
    return {k: v for k, v in planner.items() if k not in dropped}


def _same(value: Any, default: Any) -> bool:
    """Whether an option's value is its default (arrays compared element-wise)."""
    import numpy as np

    try:
        return bool(
            np.array_equal(np.asarray(value, dtype=object), np.asarray(default, dtype=object))
        )
    except (TypeError, ValueError):
        return value == default


def load_settings(name_or_path, **options: Any) -> Settings:
    """The settings of a task file (or a bundled task by name): its ``[planner]`` table with
    ``[controls] spline``/``knots``, and its ``[mpc]`` table (``goal = { site | body | qpos = ...,
    tolerance = ... }`` included), then ``options`` on top (``Settings.replace``). A bad table is a
    ``TaskError`` naming the file; a bad option a ``HyperparameterError``."""
    path, raw = read_task_file(name_or_path)
    settings = settings_from_tables(
        raw.get("planner", {}), raw.get("mpc", {}), raw.get("controls", {}), str(path)
    )
    return settings.replace(**options)


def settings_from_tables(
    planner: Any, mpc: Any, controls: Any = None, where: str = "settings"
) -> Settings:
    """``Settings`` from a task file's tables (``TaskError`` naming ``where`` and the table)."""
    for section, table in (("planner", planner), ("mpc", mpc), ("controls", controls or {})):
        if not isinstance(table, Mapping):
            raise TaskError(f"{where}: [{section}] must be a table, got {table!r}")
    splines = {k: v for k, v in (controls or {}).items() if k in ("spline", "knots")}
    twice = sorted(set(splines) & set(planner))
    if twice:
        raise TaskError(
            f"{where}: {twice[0]} is given in [controls] and in [planner]; keep it in [controls] "
            "only"
        )
    # [planner.model] (solver options of the planning model) belongs to the task: load_task.
    planner = {k: v for k, v in planner.items() if k != "model"}
    _check_keys(planner, planner_option_names(), "planner", where)
    mpc = {
        **{k: v for k, v in mpc.items() if k != "goal"},
        **(_goal_fields(mpc["goal"], where) if "goal" in mpc else {}),
    }
    _check_keys(mpc, MPC_OPTIONS, "mpc", where)
    try:
        SamplingConfig(**splines)
    except HyperparameterError as exc:
        raise TaskError(f"{where}: [controls] {exc}") from None
    try:
        algorithm, sampling, execution = planner_configs({**planner, **splines})
    except HyperparameterError as exc:
        raise TaskError(f"{where}: [planner] {exc}") from None
    try:
        closed_loop = MpcConfig(**mpc)
    except HyperparameterError as exc:
        raise TaskError(f"{where}: [mpc] {exc}") from None
    return Settings(algorithm, sampling, execution, closed_loop)


def _check_keys(table: Mapping[str, Any], allowed, section: str, where: str) -> None:
    """An unknown key of ``[section]`` is a ``TaskError`` listing the allowed keys."""
    validate.known_keys(table, allowed, where, f"[{section}]")


def _goal_fields(goal: Any, where: str) -> dict[str, Any]:
    """``[mpc] goal = { site | body | qpos = ..., tolerance = ... }`` as ``MpcConfig`` fields."""
    if (
        not isinstance(goal, Mapping)
        or len(set(goal) & set(_GOAL_KEYS)) != 1
        or set(goal) - {*_GOAL_KEYS, "tolerance"}
    ):
        raise TaskError(
            f"{where}: [mpc] goal must be a table with one of site, body or qpos (and optionally "
            f'tolerance), e.g. goal = {{ site = "fingertip", tolerance = 0.02 }}; got {goal!r}'
        )
    fields = {_GOAL_KEYS[k]: v for k, v in goal.items() if k in _GOAL_KEYS}
    if "tolerance" in goal:
        fields["goal_tolerance"] = goal["tolerance"]
    return fields
