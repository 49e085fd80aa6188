"""How many inner iterations fit a deadline: ``SamplingConfig.deadline_ms``.

A planning step with a deadline runs ``n`` updates, ``n`` chosen before the step from the times
of the steps before it: their wall times ``t_j`` after ``n_j`` updates are fitted as
``t = a + b n`` (a: the step's fixed work, the plan choice, the warm start, the transfers; b:
one update), weighted by recency (a half-life of ``half_life`` steps), and the next step runs
``n = floor((margin * deadline - a) / b)`` updates, at least 1 and at most K. While every step
so far ran the same ``n`` the split is not identifiable and ``a = 0, b = mean(t / n)`` (an
over-estimate of b, so fewer updates: the safe side). A step over the deadline (a miss: the
step got slower than the fit said) starts the fit again from that step alone, so one slow step
is enough to adapt. The stopping rule still ends a step early. The count is an input of the
compiled step (``Planner.step(..., max_steps=n)``), so a change of ``n`` compiles nothing. The
count is predicted for the next step, not read from a clock inside the compiled loop, so a
step that slows suddenly overruns once.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_mppi import _validate as validate


class IterationBudget:
    """The iteration count of the next deadline-bound step, from the measured earlier ones.

    deadline_s: the step's budget in seconds; max_iterations: K, the most updates a step runs;
    margin: the fraction of the deadline planned for (the rest absorbs noise); half_life: how
    many steps back a measurement keeps half its weight; window: steps kept.
    """

    def __init__(
        self,
        deadline_s: float,
        max_iterations: int,
        *,
        margin: float = 0.85,
        half_life: float = 3.0,
        window: int = 30,
    ):
        self.deadline_s = validate.finite("deadline_s", deadline_s, positive=True)
        self.max_iterations = validate.integer("max_iterations", max_iterations, 1)
        self.margin, self.half_life, self.window = margin, half_life, window
        self._counts: list[int] = []
        self._seconds: list[float] = []
        self.misses = 0

    def record(self, iterations: int, seconds: float) -> None:
        """A finished step: ``iterations`` updates run in ``seconds`` of wall time."""
        if iterations < 1 or not math.isfinite(seconds):
            return
        missed = seconds > self.deadline_s
        # A miss means the step got slower than the fit said: fit again from it alone.
        keep = 0 if missed else self.window - 1
        self._counts = self._counts[len(self._counts) - keep :] + [int(iterations)]
        self._seconds = self._seconds[len(self._seconds) - keep :] + [float(seconds)]
        self.misses += missed

    def model(self) -> tuple[float, float] | None:
        """(a, b) of the fit ``t = a + b n`` (seconds), None before any step."""
        if not self._counts:
            return None
        n, t = np.asarray(self._counts, float), np.asarray(self._seconds)
        w = 0.5 ** (np.arange(len(n))[::-1] / self.half_life)
        mean_n = np.average(n, weights=w)
        spread = np.average((n - mean_n) ** 2, weights=w)
        if spread > 1e-9:
            mean_t = np.average(t, weights=w)
            b = np.average((n - mean_n) * (t - mean_t), weights=w) / spread
            a = mean_t - b * mean_n
            if b > 0 and a >= 0:
                return float(a), float(b)
        return 0.0, float(np.average(t / n, weights=w))

    def next(self) -> int:
        """The updates the next step runs (1 before any measurement)."""
        fit = self.model()
        if fit is None:
            return 1
        a, b = fit
        fits = math.floor((self.margin * self.deadline_s - a) / max(b, 1e-12))
        return int(min(max(fits, 1), self.max_iterations))
