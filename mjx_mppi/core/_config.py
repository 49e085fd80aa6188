"""What to sample and how to execute: the planner's two configs besides its algorithm.

A planner takes three values, each owning its options (STYLE.md: as each optax transform owns
its hyperparameters):

- an algorithm (``mjx_mppi.core.algorithms``: ``MPPI``, ``CovarianceAdaptation``, ``CEM``,
  ``PredictiveSampling``), the update rule with its own hyperparameters;
- ``SamplingConfig``: what to sample and for how long (N, K, the stopping rule, the seed,
  antithetic pairs, spline knots, the plan applied);
- ``ExecutionConfig``: how to execute (the MJX backend, sharding over devices, what is logged
  for recordings).

``mjx_mppi.core.algorithms._registry.planner_configs`` routes flat option names (a task
file's ``[planner]`` table, the command line's flags) to the three. Each config raises
``HyperparameterError`` naming the field, the
value and the fix on construction. Nothing here imports JAX.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.tasks._backend import BACKENDS, GRAPH_MODES

# The option vocabulary, here so that the command line's parser reads it without importing JAX.
STEP_SIZE_POLICIES = (
    "mppi",
    "fixed",
    "lipschitz",
    "diameter",
    "adaptive",
)  # mjx_mppi.core._step_size
FAMILIES = ("gaussian", "log-mppi")  # mjx_mppi.core._families.by_name builds each
PLAN_CHOICES = ("mean", "best")
SPLINES = (
    "zero",
    "linear",
    "cubic",
)  # mjx_mppi.core._splines: zero-order hold, linear, Catmull-Rom
SEED_MAX = (
    2**32 - 1
)  # jax.random.key(seed) keeps 32 bits (without jax_enable_x64): larger seeds collide


def check_seed(seed: Any, name: str = "seed") -> int:
    """A PRNG seed as an int in [0, SEED_MAX] (``HyperparameterError`` otherwise)."""
    return validate.integer(
        name, seed, 0, maximum=SEED_MAX, why="jax.random.key keeps 32 bits of the seed"
    )


@dataclasses.dataclass(frozen=True)
class SamplingConfig:
    """What the planner samples and for how long, validated on construction.

    num_samples: N rollouts per iteration (even when ``antithetic``).
    iterations: K, the most inner updates per plan (Algorithm 1).
    tolerance: stop when ``||grad F_hat||_P <= tolerance`` (Theorem 1's stationarity measure;
    0 never stops early).
    seed: PRNG seed, 0 to ``SEED_MAX`` (2^32 - 1).
    antithetic: sample ``mu +- eps`` pairs.
    knots: K spline knots, the decision steps (``mjx_mppi.core.ControlMap``: the family lives on
    the knots (K, nu), the rollout receives ``u = B k``); None (default): one decision per
    control step, the paper's. At most the horizon T (checked by the planner).
    spline: the interpolant of the knots, one of ``SPLINES``: ``"zero"`` (zero-order hold,
    default), ``"linear"`` or ``"cubic"`` (Catmull-Rom); the last two need knots >= 2.
    plan_choice: the plan applied and reported. ``"mean"`` (default): the family's mean after
    the last update, as in Algorithm 1. ``"best"`` (an ablation beyond the paper): the cheaper
    of that mean (when feasible) and the best feasible sample evaluated in the run.
    deadline_ms: a planning step's time budget in milliseconds, or None (default: every step
    runs up to ``iterations``). With it, each MPC step on the C MuJoCo plant (synchronous or
    real-time) runs as many updates as the measured times of the steps before it say fit
    (``mjx_mppi.core._deadline``), at least 1 and at most ``iterations``, the stopping rule
    still applying; an open-loop plan runs ``iterations``.
    """

    num_samples: int = 1024
    iterations: int = 10
    tolerance: float = 0.0
    seed: int = 0
    antithetic: bool = True
    knots: int | None = None
    spline: str = "zero"
    plan_choice: str = "mean"
    deadline_ms: float | None = None

    def __post_init__(self):
        """Validate every field (``HyperparameterError`` naming it)."""
        if self.deadline_ms is not None:
            validate.finite("deadline_ms", self.deadline_ms, positive=True)
        validate.integer("num_samples", self.num_samples, 2)
        validate.integer("iterations", self.iterations, 1)
        validate.finite("tolerance", self.tolerance, positive=True, allow_zero=True)
        check_seed(self.seed)
        validate.flag("antithetic", self.antithetic)
        if self.antithetic and self.num_samples % 2:
            raise HyperparameterError(
                f"num_samples must be even with antithetic sampling (pairs mu +- eps), got "
                f"{self.num_samples}; use {self.num_samples + 1} or antithetic=False"
            )
        validate.one_of("plan_choice", self.plan_choice, PLAN_CHOICES)
        validate.one_of("spline", self.spline, SPLINES)
        if self.knots is None:
            if self.spline != "zero":
                raise HyperparameterError(
                    f"spline={self.spline!r} needs knots (2 to the horizon T); leave spline "
                    "'zero' for one decision per control step"
                )
            return
        interpolating = self.spline != "zero"
        label = f"knots (spline={self.spline!r})" if interpolating else "knots"
        validate.integer(label, self.knots, 2 if interpolating else 1)

    def check_dtype(self, dtype) -> None:
        """Refuse a non-zero tolerance that over- or underflows in ``dtype``, the float dtype the
        planner computes in (``HyperparameterError`` naming the range)."""
        validate.representable("tolerance", self.tolerance, dtype, zero=True)


@dataclasses.dataclass(frozen=True)
class ExecutionConfig:
    """How the planner executes, validated on construction; nothing here changes a result
    (the backends compute the same costs, feasibility and distances; sharding the same sums).

    backend: the MJX implementation the rollouts (and the MJX plant) step with: ``"auto"``
    (default: the planner picks one for the task and device, ``Planner.backend_reason`` says
    why; ``tasks._model_check.choose_backend``: MJX-Warp on a GPU where contacts or constraints
    can occur and warp-lang is installed, MJX-JAX elsewhere), ``"jax"`` (MJX's JAX step) or
    ``"warp"`` (MuJoCo Warp; needs the ``warp`` extra; not with ``shard_samples``). A planner's
    own ``execution.backend`` is the one it chose.
    graph_mode: Warp's CUDA graph capture mode, one of ``GRAPH_MODES`` (None: MJX's default);
    with ``"auto"`` it asks for Warp, and is refused where auto picks MJX-JAX.
    shard_samples: split the N samples across all visible devices (``jax.devices()``, every
    host's after ``jax.distributed.initialize``) with a ``NamedSharding`` along N; N must be a
    multiple of the device count.
    logged_samples: M samples per iteration kept in the trace for recordings (0: no trace).
    curvature_diagnostic: report ``L_hat`` every iteration even when the step rule does not
    need it (an (m, m) covariance and its eigendecomposition per iteration, so off by default).
    """

    backend: str = "auto"
    graph_mode: str | None = None
    shard_samples: bool = False
    logged_samples: int = 0
    curvature_diagnostic: bool = False

    def __post_init__(self):
        """Validate every field, and what does not combine with Warp."""
        validate.one_of("backend", self.backend, ("auto", *BACKENDS))
        validate.flag("shard_samples", self.shard_samples)
        validate.flag("curvature_diagnostic", self.curvature_diagnostic)
        validate.integer("logged_samples", self.logged_samples, 0)
        if self.graph_mode is not None:
            validate.one_of("graph_mode", self.graph_mode, GRAPH_MODES)
            if self.backend == "jax":
                raise HyperparameterError(
                    f"graph_mode ({self.graph_mode!r}) applies to backend='warp' only; "
                    "drop it or set backend='warp'"
                )
        if self.backend == "warp" and self.shard_samples:
            raise HyperparameterError(
                "shard_samples is not supported with backend='warp' (Warp steps every sample "
                "on one device); use shard_samples=False or backend='jax'"
            )


SAMPLING_OPTIONS = tuple(f.name for f in dataclasses.fields(SamplingConfig))
EXECUTION_OPTIONS = tuple(f.name for f in dataclasses.fields(ExecutionConfig))
