"""The control parametrisation: spline knots, a fixed linear map to the controls ``u = B k``.

The decision variable of the paper is ``u`` (T, nu), one control per control step. With
``SamplingConfig(knots=K, spline=...)`` it is the knot array ``k`` (K, nu) instead, and the
controls the rollout receives are ``u = B k``, B (T, K) built once here from the knot times and
the interpolant. Since the map is fixed and linear, the paper's method carries over as it is
with ``g(k) = f0(B k)`` and ``C_k = {k : B k in C}``: the sampling family lives on the knots,
the free energy, its gradient and the stopping rule are those of ``g`` on ``C_k``; the
quadratic cost's Hessian becomes ``Q_k = B~^T Q B~`` (``B~ = B kron I_nu``) and the diameter
bound is taken on the knot box containing ``C_k`` (docs/splines.md).

Knots sit on the control grid, so every knot is one control (``B[t_i] = e_i``) and the rows of
B sum to one (a constant is kept). Interpolants, over control steps t = 0..T-1:

- ``zero``: zero-order hold. Knot i at ``t_i = floor(i T / K)`` holds until the next knot
  (segments of equal length, +-1). ``K = T`` is the identity: one decision per step.
- ``linear``: knots at ``t_i = round(i (T-1) / (K-1))`` (first and last control included),
  linear in between. Reproduces every line exactly; K >= 2.
- ``cubic``: Catmull-Rom on the same knots, i.e. the cubic Hermite spline whose slope at a knot
  is that of the parabola through it and its two neighbours (the parabola through the first or
  last three knots at the ends); on equally spaced knots this is exactly Catmull-Rom's
  ``(k_{i+1} - k_{i-1}) / 2h``. C1, local (a control depends on four knots), reproduces every
  quadratic exactly (not cubics). It overshoots: knots inside ``[l, h]`` give controls inside
  ``[l - o (h - l), h + o (h - l)]`` with ``o = overshoot`` (at most 1/8 between equally spaced
  interior knots); under ``controls = "reject"`` such a sample is infeasible, under ``"clip"``
  it is clipped, both on the interpolated controls. K >= 2 (two knots: a line).

Per-step (``knots`` unset, the default) is the identity without any matrix product: the
paper's decision variable, bit for bit today's plans.

The warm start evaluates the previous spline one control step later at the knot times,
``k'_i = u(t_i + 1)`` (``u(T-1)`` held beyond the horizon): ``k' = S k`` with S the rows
``t_i + 1`` of B. Per-step this is the old shift (drop the first control, repeat the last).
A warm start by a real number ``s`` of control steps (the time elapsed between two replans of a
planner that runs beside the plant: ``ControlMap.shift_by``) evaluates the spline at
``t_i + s`` the same way; per-step it holds: ``u'_i = u(floor(i + s))``.

Reading a plan at a time (``ControlMap.evaluate``, ``Planner.action``, ``Plan.action``): the
rollouts hold control ``u_t`` for the whole control step t, so by default the control at a real
control step ``c`` is ``u_floor(c)``, the one the planner assumed; ``smooth=True`` evaluates a
linear or cubic spline at ``c`` itself (as hydrax's ``get_action`` interpolates), which a plant
faster than the control rate then follows between control steps. Control steps within
``SNAP = 1e-4`` below an integer count as that integer (``0.15 / 0.05`` is 2.9999998 in float32).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core._families import shift_sequence

# Real control steps this close below an integer count as that integer (float32 times).
SNAP = 1e-4


def knot_times(spline: str, knots: int, horizon: int) -> np.ndarray:
    """The control steps (K,) int of the knots of ``spline`` over a horizon of T control steps."""
    i = np.arange(knots)
    if spline == "zero":
        return i * horizon // knots
    # round(i (T-1) / (K-1)) in integers: halves round up, no float error.
    return (2 * i * (horizon - 1) + knots - 1) // (2 * (knots - 1))


def _parabola_slopes(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Slopes (K, ...) at the knots: of the parabola through each knot and its neighbours (the
    first or last three at the ends), a line for two knots. times (K,), values (K, ...)."""
    if len(times) == 2:
        slope = (values[1] - values[0]) / (times[1] - times[0])
        return np.stack([slope, slope])
    h = np.diff(times).astype(np.float64).reshape(-1, *[1] * (values.ndim - 1))
    secant = np.diff(values, axis=0) / h
    h0, h1, d0, d1 = h[:-1], h[1:], secant[:-1], secant[1:]
    interior = (h1 * d0 + h0 * d1) / (h0 + h1)  # the parabola's slope at its middle knot
    first = d0[0] - h0[0] * (d1[0] - d0[0]) / (h0[0] + h1[0])
    last = d1[-1] + h1[-1] * (d1[-1] - d0[-1]) / (h0[-1] + h1[-1])
    return np.concatenate([first[None], interior, last[None]])


def _slope_matrix(times: np.ndarray) -> np.ndarray:
    """D (K, K): the knot slopes of ``_parabola_slopes`` are ``D @ values`` (they are linear)."""
    return _parabola_slopes(times, np.eye(len(times)))


def interpolate(spline: str, times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The spline through ``values`` (K, ...) at knot ``times`` (K,), evaluated at the control
    steps ``at`` (n,) inside ``[times[0], T-1]``: (n, ...). Linear in ``values``."""
    values = np.asarray(values, np.float64)
    if spline == "zero":
        return values[np.searchsorted(times, at, side="right") - 1]
    segment = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
    width = (times[segment + 1] - times[segment]).astype(np.float64)
    s = ((at - times[segment]) / width).reshape(-1, *[1] * (values.ndim - 1))
    left, right = values[segment], values[segment + 1]
    if spline == "linear":
        return (1 - s) * left + s * right
    slopes = _parabola_slopes(times, values)
    scale = width.reshape(s.shape)
    return (
        (2 * s**3 - 3 * s**2 + 1) * left
        + (s**3 - 2 * s**2 + s) * scale * slopes[segment]
        + (-2 * s**3 + 3 * s**2) * right
        + (s**3 - s**2) * scale * slopes[segment + 1]
    )


@dataclasses.dataclass(frozen=True, eq=False)
class ControlMap:
    """``u = B k``: knots (K, nu) to controls (T, nu); ``basis`` None is per-step (B = I).

    spline: one of ``config.SPLINES``; horizon: T control steps; knot_times (K,) int: the control
    step
    of each knot; basis (T, K) float64 or None.
    """

    spline: str
    horizon: int
    knot_times: np.ndarray
    basis: np.ndarray | None

    @property
    def per_step(self) -> bool:
        """One decision per control step, no matrix product (the paper's decision variable)."""
        return self.basis is None

    @property
    def num_knots(self) -> int:
        """K, the decision steps (T per-step)."""
        return len(self.knot_times)

    @property
    def overshoot(self) -> float:
        """``o = max_t sum_i max(-B_ti, 0)``: knots in [l, h] give controls in [l - o w, h + o w], w
        = h - l."""
        return 0.0 if self.per_step else float(np.max(np.sum(np.maximum(-self.basis, 0.0), axis=1)))

    def to_controls(self, knots):
        """``B k``: knots (..., K, nu) -> controls (..., T, nu). Traceable."""
        if self.per_step:
            return knots
        basis = jnp.asarray(self.basis, knots.dtype)
        # HIGHEST: no reduced-precision (TF32) products on a GPU; zero with K = T stays exact.
        return jnp.einsum("tk,...kn->...tn", basis, knots, precision=jax.lax.Precision.HIGHEST)

    def fit(self, controls):
        """The knots of a control sequence (T, nu): its values at the knot times, (K, nu)."""
        return controls if self.per_step else controls[jnp.asarray(self.knot_times)]

    def shift(self, knots):
        """The warm start ``k' = S k``: the spline one control step later at the knot times,
        (K, ...) -> (K, ...); per-step, the first control dropped and the last repeated."""
        if self.per_step:
            return shift_sequence(knots)
        shifted = self.basis[np.minimum(self.knot_times + 1, self.horizon - 1)]
        return jnp.tensordot(
            jnp.asarray(shifted, knots.dtype), knots, axes=1, precision=jax.lax.Precision.HIGHEST
        )

    def shift_by(self, knots, steps):
        """The warm start by ``steps`` control steps, a real >= 0 (traceable): the spline at the
        knot times ``t_i + steps`` (``u(T-1)`` held beyond the horizon); per-step the hold
        ``u'_i = u(floor(i + steps))``. ``steps = 1`` is ``shift``, 0 the identity. (K, ...)."""
        at = jnp.asarray(self.knot_times, jnp.result_type(float)) + steps
        flat = knots.reshape(knots.shape[0], -1)
        return self.evaluate(flat, at, smooth=True).reshape(knots.shape)

    def evaluate(self, knots, at, *, smooth: bool = False):
        """The controls of knots (K, nu) at real control steps ``at`` (n,), clamped to
        ``[0, T-1]``: (n, nu). Traceable. Default the control of the control step containing
        each (the rollouts' zero-order hold: row ``floor(at)`` of ``B k``); ``smooth`` evaluates
        a linear or cubic spline at ``at`` itself (per-step and zero-order knots hold either
        way). Not clipped to the control box (``Task.applied_controls`` does that)."""
        dtype = jnp.result_type(knots.dtype, float)
        horizon = self.horizon
        at = jnp.clip(jnp.asarray(at, dtype), 0, horizon - 1)
        if not smooth or self.spline == "zero" or self.per_step:
            step = jnp.clip(jnp.floor(at + SNAP).astype(jnp.int32), 0, horizon - 1)
            if self.per_step:
                return knots[step]
            rows = jnp.asarray(self.basis, dtype)[step]
            return jnp.tensordot(rows, knots, axes=1, precision=jax.lax.Precision.HIGHEST)
        times = jnp.asarray(self.knot_times, dtype)
        segment = jnp.clip(jnp.searchsorted(times, at, side="right") - 1, 0, self.num_knots - 2)
        width = times[segment + 1] - times[segment]
        s = ((at - times[segment]) / width)[:, None]
        left, right = knots[segment], knots[segment + 1]
        if self.spline == "linear":
            return (1 - s) * left + s * right
        slopes = jnp.tensordot(
            jnp.asarray(_slope_matrix(self.knot_times), dtype),
            knots,
            axes=1,
            precision=jax.lax.Precision.HIGHEST,
        )
        scale = width[:, None]
        return (
            (2 * s**3 - 3 * s**2 + 1) * left
            + (s**3 - 2 * s**2 + s) * scale * slopes[segment]
            + (-2 * s**3 + 3 * s**2) * right
            + (s**3 - s**2) * scale * slopes[segment + 1]
        )

    def knot_hessian(self, hessian, nu: int) -> np.ndarray:
        """``Q_k = B~^T Q B~`` with ``B~ = B kron I_nu``: the Hessian (T nu, T nu) in the flattened
        controls -> the Hessian (K nu, K nu) in the flattened knots."""
        if self.per_step:
            return np.asarray(hessian)
        lift = np.kron(self.basis, np.eye(nu))
        return lift.T @ np.asarray(hessian, np.float64) @ lift

    def knot_box(self, lower, upper) -> tuple[np.ndarray, np.ndarray]:
        """The smallest box (K nu,) containing ``{k : B k in [lower, upper]}`` for a control box
        (nu,): the control box at every knot (each knot is a control, and constant knots stay
        constant), flattened like the knots."""
        return np.tile(lower, self.num_knots), np.tile(upper, self.num_knots)


def make_control_map(spline: str, knots: int | None, horizon: int) -> ControlMap:
    """The map for ``SamplingConfig.spline`` / ``knots`` (validated there) over T = ``horizon``
    control steps; ``HyperparameterError`` when there are more knots than control steps."""
    if knots is None:
        return ControlMap("zero", horizon, np.arange(horizon), None)
    if knots > horizon:
        raise HyperparameterError(
            f"knots ({knots}) cannot exceed the horizon T = {horizon} control steps; use knots <= "
            f"{horizon} "
            "(knots unset: one decision per control step) or a longer horizon"
        )
    times = knot_times(spline, knots, horizon)
    return ControlMap(
        spline, horizon, times, interpolate(spline, times, np.eye(knots), np.arange(horizon))
    )
