"""Receding-horizon options: plain, immutable data, validated on construction."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError

PLANTS = ("mujoco", "mjx")
# What an MPC step does where the plan is infeasible (MpcConfig.on_infeasible).
ON_INFEASIBLE = ("best_feasible", "stop", "mean")


@dataclasses.dataclass(frozen=True)
class MpcConfig:
    """Receding-horizon options, validated on construction (``HyperparameterError``).

    max_steps: the most MPC steps (plant steps).
    goal_tolerance: success when ``||q[goal_coordinates] - q*[goal_coordinates]|| <= tol``,
    or, with ``goal_site``/``goal_body``, when that site's/body's world position is within tol
    of its cost term's target (the task needs a ``[[cost.site]]``/``[[cost.body]]`` on it).
    goal_coordinates: qpos indices of the goal test (default: every qpos with a cost weight).
    goal_site, goal_body: a task-space goal (names; at most one of the three goal fields).
    plant: ``"mujoco"`` (C MuJoCo, default) or ``"mjx"`` (one compiled episode).
    A task file's ``[mpc] goal = { site = "fingertip", tolerance = 0.02 }`` (or ``body = ...``,
    or ``qpos = [indices]``) sets these (``mjx_mppi.load_settings``).
    initial_mean: the first mean of the episode, (nu,) held over the horizon or (T, nu)
    (default: the task's nominal ``ctrl0``, its file's ``[start] ctrl``); warm starts follow.
    Its shape and control box are checked against the task when the episode starts.
    on_infeasible: where the plan of a step is infeasible, ``"best_feasible"`` (default) applies
    the best feasible candidate of that step (the plan stays the mean at every step where the
    mean is feasible; the step counts as a fallback), ``"stop"`` ends the episode there, and
    ``"mean"`` applies the infeasible plan anyway. With no feasible candidate at all,
    ``"best_feasible"`` stops too; the reason names the constraints that rejected the mean and
    the samples.
    hold_steps: success needs the goal test to hold for this many consecutive MPC steps (1: the
    first touch). stop_at_goal: end the episode once the hold is met (default); False runs all
    ``max_steps`` (success: the hold was met at some point and the episode did not fail).
    realtime: run the episode in wall-clock time with the planner beside the plant
    (``mjx_mppi.mpc.AsyncPlanner``: it replans continuously on the newest state while the
    plant, paced to the wall clock, reads the newest plan at every physics step); C MuJoCo
    plant only. compensate_delay: under ``realtime``, plan from the state predicted for the
    time the plan takes effect (default) instead of the measured one.
    """

    max_steps: int = 100
    goal_tolerance: float = 0.25
    goal_coordinates: Sequence[int] | None = None
    goal_site: str | None = None
    goal_body: str | None = None
    plant: str = "mujoco"
    initial_mean: Any = None
    on_infeasible: str = "best_feasible"
    hold_steps: int = 1
    stop_at_goal: bool = True
    realtime: bool = False
    compensate_delay: bool = True

    def __post_init__(self):
        """Validate every field; ``goal_coordinates`` and ``initial_mean`` become tuples, so the
        config is hashable (compiled episodes are cached by it)."""
        validate.integer("max_steps", self.max_steps, 1)
        validate.finite("goal_tolerance", self.goal_tolerance, positive=True, allow_zero=True)
        validate.one_of("plant", self.plant, PLANTS)
        validate.one_of("on_infeasible", self.on_infeasible, ON_INFEASIBLE)
        validate.integer("hold_steps", self.hold_steps, 1)
        if self.hold_steps > self.max_steps:
            raise HyperparameterError(
                f"hold_steps ({self.hold_steps}) cannot exceed max_steps ({self.max_steps}): the "
                "goal could never be held that long; raise max_steps or lower hold_steps"
            )
        validate.flag("realtime", self.realtime)
        validate.flag("compensate_delay", self.compensate_delay)
        if self.realtime and self.plant != "mujoco":
            raise HyperparameterError(
                f"realtime runs the C MuJoCo plant in wall-clock time, got plant = {self.plant!r}; "
                'use plant = "mujoco" or drop realtime'
            )
        if not isinstance(self.stop_at_goal, bool):
            raise HyperparameterError(
                f"stop_at_goal must be true or false, got {self.stop_at_goal!r}"
            )
        coords = self.goal_coordinates
        if coords is not None:
            if (
                isinstance(coords, (str, bytes))
                or not isinstance(coords, Sequence)
                or not coords
                or not all(
                    isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in coords
                )
            ):
                raise HyperparameterError(
                    f"goal_coordinates must be a non-empty list of qpos indices, got {coords!r}"
                )
            object.__setattr__(self, "goal_coordinates", tuple(coords))
        if self.initial_mean is not None:
            mean = validate.real_array(self.initial_mean)
            if (
                mean is None
                or mean.ndim not in (1, 2)
                or not mean.size
                or not np.isfinite(mean).all()
            ):
                raise HyperparameterError(
                    "initial_mean must be a finite (nu,) vector or (T, nu) array of controls, got "
                    f"{self.initial_mean!r}"
                )
            object.__setattr__(
                self,
                "initial_mean",
                tuple(map(tuple, mean.tolist())) if mean.ndim == 2 else tuple(mean.tolist()),
            )
        for name in ("goal_site", "goal_body"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise HyperparameterError(
                    f"{name} must be a site/body name (a string), got {value!r}"
                )
        given = [
            n
            for n in ("goal_coordinates", "goal_site", "goal_body")
            if getattr(self, n) is not None
        ]
        if len(given) > 1:
            raise HyperparameterError(f"give one goal, not {' and '.join(given)}; drop all but one")
