"""A plan read by time: the control at any instant of a planned control sequence, on the host.

A planner that runs beside a plant (``mjx_mppi.mpc.realtime``) publishes each new plan as a
``Plan``: the controls (T, nu) it chose, the time its first control takes effect, and how to
read it between control steps. A plant loop at its own rate (C MuJoCo at 500 Hz, a robot's
driver) calls ``plan.action(t)`` with its own clock: numpy only, no device call and no lock,
so it never waits for the planner. ``Planner.action(controls, t)`` is the same reading as a
traceable JAX function (``t`` from the plan's start), for loops that stay on the device.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core._splines import SNAP, interpolate


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """A chosen control sequence with the time its first control takes effect.

    controls (T, nu): the decision controls as the plant receives them (``Planner.step``'s or
    ``replan``'s first value: ``B k``, clipped under ``controls = "clip"``); start: the time of
    ``controls[0]`` on the caller's clock (seconds); period: the control period (the MJCF
    timestep times ``Task.control_period``); spline, knot_times: the knots' interpolant and the
    control steps of the knots (``ControlMap``; per-step: "zero" and every step); lower, upper:
    the control box the controls are clipped to under ``"clip"`` (None under ``"reject"``).
    Make one with ``Planner.make_plan(controls, start)``.
    """

    controls: np.ndarray
    start: float
    period: float
    spline: str = "zero"
    knot_times: np.ndarray | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None

    def __post_init__(self):
        """Store the controls as a read-only float64 (T, nu) array; check the times."""
        controls = np.array(self.controls, np.float64)
        if controls.ndim != 2 or not len(controls) or not np.isfinite(controls).all():
            raise HyperparameterError(
                "Plan controls must be a finite (T, nu) array (the first value of planner.step "
                f"or replan), got shape {controls.shape}"
            )
        controls.setflags(write=False)
        object.__setattr__(self, "controls", controls)
        if not (np.isfinite(self.start) and np.isfinite(self.period) and self.period > 0):
            raise HyperparameterError(
                f"Plan needs a finite start and a period > 0, got start={self.start!r}, "
                f"period={self.period!r}"
            )

    @property
    def horizon(self) -> int:
        """T, the control steps of the plan."""
        return len(self.controls)

    @property
    def end(self) -> float:
        """The time the plan's last control step ends (later reads hold the last control)."""
        return self.start + self.horizon * self.period

    def step_at(self, t: float) -> float:
        """The real control step of time ``t`` on the plan's clock, clamped to [0, T-1]."""
        return float(np.clip((t - self.start) / self.period, 0.0, self.horizon - 1))

    def action(self, t: float, *, smooth: bool = False) -> np.ndarray:
        """The control (nu,) at time ``t`` (the caller's clock, the plan's ``start`` on it):
        the control step containing ``t``, as the rollouts held it; ``smooth`` evaluates a
        linear or cubic spline at ``t`` itself. Before ``start`` the first control, after the
        horizon the last."""
        at = self.step_at(t)
        if not smooth or self.spline == "zero" or self.knot_times is None:
            return self.controls[min(int(np.floor(at + SNAP)), self.horizon - 1)].copy()
        knots = self.controls[self.knot_times]
        value = interpolate(self.spline, self.knot_times, knots, np.array([at]))[0]
        if self.lower is not None:
            value = np.clip(value, self.lower, self.upper)
        return value
