"""Planner and closed-loop options: plain, immutable data, validated on construction.

A config holds what the user chose; the planner and the MPC loop read it. Both classes
raise ``HyperparameterError`` naming the field, the value and the fix, and ``for_task``
merges a task file's ``[planner]`` / ``[mpc]`` defaults with keyword overrides. This module
imports only the validators, so every layer (task files included) can use it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mjx_mppi import validate
from mjx_mppi.errors import HyperparameterError, TaskError

STEP_SIZE_POLICIES = ("mppi", "fixed", "lipschitz", "diameter", "adaptive")
PLAN_CHOICES = ("mean", "best")
PLANTS = ("mujoco", "mjx")
BACKENDS = ("jax", "warp")  # mjx_mppi.backend
# warp.JaxCallableGraphMode by lower-case name; None leaves MJX's default (JAX on a CPU, WARP on a GPU).
GRAPH_MODES = ("none", "jax", "warp", "warp_staged", "warp_staged_ex")
FAMILIES = ("gaussian", "log-mppi")  # mjx_mppi.families.by_name builds each
ALGORITHMS = ("mppi", "cov-adapt", "cem", "predictive")  # mjx_mppi.update_rules
# The step-size policies each algorithm accepts: L_Sigma's closed forms hold for a fixed Sigma,
# and CEM's step is its smoothing, predictive sampling's the unit jump to the best candidate.
ALGORITHM_STEP_SIZES = {"mppi": STEP_SIZE_POLICIES, "cov-adapt": ("mppi", "fixed", "adaptive"),
                        "cem": ("mppi",), "predictive": ("mppi",)}
SPLINES = ("zero", "linear", "cubic")  # mjx_mppi.controls: zero-order hold, linear, Catmull-Rom
SEED_MAX = 2**32 - 1  # jax.random.key(seed) keeps 32 bits (without jax_enable_x64): larger seeds collide


def check_seed(seed: Any, name: str = "seed") -> int:
    """A PRNG seed as an int in [0, SEED_MAX] (``HyperparameterError`` otherwise)."""
    return validate.integer(name, seed, 0, maximum=SEED_MAX, why="jax.random.key keeps 32 bits of the seed")


def _merge(cls, defaults: Mapping[str, Any], overrides: Mapping[str, Any], kind: str):
    """``cls(**defaults, **overrides)``, overrides of None keeping the default."""
    fields = {f.name for f in dataclasses.fields(cls)}
    for key in overrides:
        if key not in fields:
            raise HyperparameterError(f"unknown {kind} option {key!r}; options are {sorted(fields)}")
    values = dict(defaults)
    values.update({k: v for k, v in overrides.items() if v is not None})
    return cls(**values)


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Planner hyperparameters, validated on construction (``HyperparameterError``).

    num_samples: N rollouts per iteration (even when ``antithetic``).
    iterations: K, the most inner updates per plan.
    temperature: tau > 0.
    sigma: sampling standard deviation > 0: a scalar, or one per (horizon step, actuator).
    step_size: one of ``STEP_SIZE_POLICIES``.
    eta: the step for ``step_size="fixed"``.
    tolerance: stop when ``||grad F_hat||_P <= tolerance`` (0 never stops early).
    antithetic: sample ``mu +- eps`` pairs.
    seed: PRNG seed, 0 to ``SEED_MAX`` (2^32 - 1).
    adaptive_min_step, adaptive_max_step: bounds on the adaptive step.
    logged_samples: M samples per iteration kept in the trace for recordings (0: no trace).
    curvature_diagnostic: report ``L_hat`` every iteration even when the step policy does not
    need it (an (m, m) covariance and its eigendecomposition per iteration, so off by
    default; ``adaptive`` always computes it).
    plan_choice: the plan applied and reported. ``"mean"`` (default): the family's mean after
    the last update, as in Algorithm 1. ``"best"`` (an ablation beyond the paper): the
    cheaper of that mean (when feasible) and the best feasible sample evaluated in the run.
    shard_samples: split the N samples across all visible devices (``jax.devices()``, every
    host's after ``jax.distributed.initialize``) with a ``NamedSharding`` along N; the
    reductions over samples become cross-device. N must be a multiple of the device count.
    backend: the MJX implementation the rollouts (and the MJX plant) step with, one of
    ``BACKENDS``: ``"jax"`` (default, MJX's JAX step) or ``"warp"`` (MuJoCo Warp; needs the
    ``warp`` extra; not with ``shard_samples``). Same costs, feasibility and distances.
    graph_mode: Warp's CUDA graph capture mode, one of ``GRAPH_MODES`` (None: MJX's default).
    family: the sampling family, one of ``FAMILIES``: ``"gaussian"`` (the paper's fixed
    covariance, default) or ``"log-mppi"`` (Log-MPPI's normal log-normal noise of the same
    variance, ``families.LogNormalMixtureFamily.with_variance``). ``Planner(family=...)``
    overrides it with any family object.
    algorithm: the update rule, one of ``ALGORITHMS`` (``mjx_mppi.update_rules``, docs/algorithms.md):
    ``"mppi"`` (the paper's preconditioned step on ``family``, default), ``"cov-adapt"`` (the same
    step on the Gaussian with learned diagonal sigma, theta = (mu, log sigma), natural-gradient
    preconditioner), ``"cem"`` (cross-entropy method: refit mean and variance to the elites) or
    ``"predictive"`` (predictive sampling: the mean jumps to the cheapest feasible candidate).
    ``cov-adapt`` and ``cem`` use their own family (``family`` must stay ``"gaussian"``), start at
    ``sigma`` and keep sigma in [sigma_min, sigma_max]; ``cem`` and ``predictive`` take
    ``step_size="mppi"`` only (CEM's step is ``smoothing``).
    elite_fraction: CEM's elites, this fraction of N (rounded, at least 1), in (0, 1].
    smoothing: CEM's ``theta <- (1 - a) theta + a refit`` (mean and variance), a in (0, 1].
    sigma_min, sigma_max: the range of the learned sigma (scalars or one per step and actuator;
    None: 0.1 and 10 times ``sigma``); ``cov-adapt`` and ``cem`` only.
    knots: K spline knots, the decision steps (``mjx_mppi.controls``; the family lives on the
    knots (K, nu), the rollout receives ``u = B k``); None (default): one decision per control
    step, the paper's. At most the horizon T (checked by the planner).
    spline: the interpolant of the knots, one of ``SPLINES``: ``"zero"`` (zero-order hold,
    default), ``"linear"`` or ``"cubic"`` (Catmull-Rom); the last two need knots >= 2.
    """

    num_samples: int = 1024
    iterations: int = 10
    temperature: float = 1.0
    sigma: Any = 1.0
    step_size: str = "mppi"
    eta: float = 1.0
    tolerance: float = 0.0
    antithetic: bool = True
    seed: int = 0
    adaptive_min_step: float = 0.1
    adaptive_max_step: float = 20.0
    logged_samples: int = 0
    curvature_diagnostic: bool = False
    plan_choice: str = "mean"
    shard_samples: bool = False
    backend: str = "jax"
    graph_mode: str | None = None
    family: str = "gaussian"
    algorithm: str = "mppi"
    elite_fraction: float = 0.1
    smoothing: float = 0.9
    sigma_min: Any = None
    sigma_max: Any = None
    knots: int | None = None
    spline: str = "zero"

    def __post_init__(self):
        """Validate every field (``HyperparameterError`` naming it)."""
        for name, minimum in (("num_samples", 2), ("iterations", 1), ("logged_samples", 0)):
            validate.integer(name, getattr(self, name), minimum)
        check_seed(self.seed)
        for name in ("antithetic", "shard_samples", "curvature_diagnostic"):
            validate.flag(name, getattr(self, name))
        if self.antithetic and self.num_samples % 2:
            raise HyperparameterError(
                f"num_samples must be even with antithetic sampling (pairs mu +- eps), got "
                f"{self.num_samples}; use {self.num_samples + 1} or antithetic=False"
            )
        for name in ("temperature", "eta", "adaptive_min_step", "adaptive_max_step"):
            validate.finite(name, getattr(self, name), positive=True)
        validate.finite("tolerance", self.tolerance, positive=True, allow_zero=True)
        if self.adaptive_min_step > self.adaptive_max_step:
            raise HyperparameterError(
                f"adaptive_min_step ({self.adaptive_min_step}) must not exceed adaptive_max_step "
                f"({self.adaptive_max_step})"
            )
        sigma = validate.real_array(self.sigma)
        if sigma is None or not np.isfinite(sigma).all() or (sigma <= 0).any():
            raise HyperparameterError(
                f"sigma must be a finite number > 0 (or an array of them, one per step and actuator), "
                f"got {self.sigma!r}"
            )
        validate.one_of("step_size", self.step_size, STEP_SIZE_POLICIES)
        validate.one_of("plan_choice", self.plan_choice, PLAN_CHOICES)
        validate.one_of("family", self.family, FAMILIES)
        self._check_backend()
        self._check_algorithm()
        self._check_spline()

    def _check_algorithm(self) -> None:
        """``algorithm`` and its own options, and the step sizes and family it takes."""
        validate.one_of("algorithm", self.algorithm, ALGORITHMS)
        for name in ("elite_fraction", "smoothing"):
            if validate.finite(name, getattr(self, name), positive=True) > 1:
                raise HyperparameterError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        allowed = ALGORITHM_STEP_SIZES[self.algorithm]
        if self.step_size not in allowed:
            raise HyperparameterError(f"step_size={self.step_size!r} does not apply to algorithm={self.algorithm!r}; "
                                      f"use one of {list(allowed)}")
        learned = self.algorithm in ("cov-adapt", "cem")
        if learned and self.family != "gaussian":
            raise HyperparameterError(f"algorithm={self.algorithm!r} samples its own Gaussian with learned sigma; "
                                      f"drop family={self.family!r} (use 'gaussian')")
        for name in ("sigma_min", "sigma_max"):
            value = getattr(self, name)
            if value is None:
                continue
            if not learned:
                raise HyperparameterError(f"{name} applies to algorithm 'cov-adapt' or 'cem' only; drop it or set "
                                          "the algorithm")
            array = validate.real_array(value)
            if array is None or not np.isfinite(array).all() or (array <= 0).any():
                raise HyperparameterError(f"{name} must be a finite number > 0 (or an array of them), got {value!r}")

    def _check_spline(self) -> None:
        """``spline`` and ``knots``: a name of ``SPLINES``; an integer >= 1, >= 2 when interpolating."""
        validate.one_of("spline", self.spline, SPLINES)
        if self.knots is None:
            if self.spline != "zero":
                raise HyperparameterError(f"spline={self.spline!r} needs knots (2 to the horizon T); leave spline "
                                          "'zero' for one decision per control step")
            return
        validate.integer("knots" if self.spline == "zero" else f"knots (spline={self.spline!r})", self.knots,
                         1 if self.spline == "zero" else 2)

    def _check_backend(self) -> None:
        """``backend`` and ``graph_mode``, and what does not combine with Warp."""
        validate.one_of("backend", self.backend, BACKENDS)
        if self.graph_mode is not None:
            validate.one_of("graph_mode", self.graph_mode, GRAPH_MODES)
            if self.backend != "warp":
                raise HyperparameterError(f"graph_mode ({self.graph_mode!r}) applies to backend='warp' only; "
                                          "drop it or set backend='warp'")
        if self.backend == "warp" and self.shard_samples:
            raise HyperparameterError("shard_samples is not supported with backend='warp' (Warp steps every sample "
                                      "on one device); use shard_samples=False or backend='jax'")

    def check_dtype(self, dtype) -> None:
        """Refuse a continuous hyperparameter that over- or underflows in ``dtype``, the float
        dtype the planner computes in (float32 unless jax_enable_x64): temperature, eta, the
        adaptive bounds, smoothing and a non-zero tolerance as they are, sigma (and its learned
        bounds) through sigma^2 (the variance; the score divides by it). ``HyperparameterError`` naming the field and the range."""
        for name in ("temperature", "eta", "adaptive_min_step", "adaptive_max_step", "tolerance", "smoothing"):
            validate.representable(name, getattr(self, name), dtype, zero=name == "tolerance")
        for name in ("sigma", "sigma_min", "sigma_max"):
            for value in np.unique(np.asarray(getattr(self, name) if getattr(self, name) is not None else [], np.float64)):
                validate.representable(name, value, dtype, power=2)

    def sigma_array(self, horizon: int, nu: int) -> np.ndarray:
        """``sigma`` as an array for ``horizon`` decision steps (T, or K knots) and nu: a scalar,
        (nu,), (T, 1) or (T, nu), else ``HyperparameterError``."""
        sigma = np.asarray(self.sigma, dtype=np.float64)
        if sigma.ndim and sigma.shape not in ((horizon, nu), (nu,), (horizon, 1)):
            raise HyperparameterError(
                f"sigma has shape {sigma.shape}; expected a scalar, ({nu},) or "
                f"({horizon}, {nu}) for {horizon} decision steps (the horizon, or the knots) and {nu} decision actuators"
            )
        return sigma

    @classmethod
    def for_task(cls, task, **overrides) -> "PlannerConfig":
        """``task.planner_defaults`` (its file's ``[planner]``) with keyword overrides (None = keep)."""
        return _merge(cls, task.planner_defaults, overrides, "planner")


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
    or ``qpos = [indices]``) sets these.
    initial_mean: the first mean of the episode, (nu,) held over the horizon or (T, nu)
    (default: the task's nominal ``ctrl0``, its file's ``[start] ctrl``); warm starts follow.
    Its shape and control box are checked against the task when the episode starts.
    """

    max_steps: int = 100
    goal_tolerance: float = 0.25
    goal_coordinates: Sequence[int] | None = None
    goal_site: str | None = None
    goal_body: str | None = None
    plant: str = "mujoco"
    initial_mean: Any = None

    def __post_init__(self):
        """Validate every field; ``goal_coordinates`` and ``initial_mean`` become tuples, so the
        config is hashable (compiled episodes are cached by it)."""
        validate.integer("max_steps", self.max_steps, 1)
        validate.finite("goal_tolerance", self.goal_tolerance, positive=True, allow_zero=True)
        validate.one_of("plant", self.plant, PLANTS)
        coords = self.goal_coordinates
        if coords is not None:
            if (
                isinstance(coords, (str, bytes))
                or not isinstance(coords, Sequence)
                or not coords
                or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in coords)
            ):
                raise HyperparameterError(f"goal_coordinates must be a non-empty list of qpos indices, got {coords!r}")
            object.__setattr__(self, "goal_coordinates", tuple(coords))
        if self.initial_mean is not None:
            mean = validate.real_array(self.initial_mean)
            if mean is None or mean.ndim not in (1, 2) or not mean.size or not np.isfinite(mean).all():
                raise HyperparameterError(
                    f"initial_mean must be a finite (nu,) vector or (T, nu) array of controls, got {self.initial_mean!r}"
                )
            object.__setattr__(self, "initial_mean", tuple(map(tuple, mean.tolist())) if mean.ndim == 2 else tuple(mean.tolist()))
        for name in ("goal_site", "goal_body"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise HyperparameterError(f"{name} must be a site/body name (a string), got {value!r}")
        given = [n for n in ("goal_coordinates", "goal_site", "goal_body") if getattr(self, n) is not None]
        if len(given) > 1:
            raise HyperparameterError(f"give one goal, not {' and '.join(given)}; drop all but one")

    @classmethod
    def for_task(cls, task, **overrides) -> "MpcConfig":
        """``task.mpc_defaults`` (its file's ``[mpc]``) with keyword overrides (None = keep)."""
        return _merge(cls, task.mpc_defaults, overrides, "MPC")


def _goal_fields(goal: Any, where: str) -> dict[str, Any]:
    """``[mpc] goal = { site | body | qpos = ..., tolerance = ... }`` as MpcConfig fields."""
    keys = {"site": "goal_site", "body": "goal_body", "qpos": "goal_coordinates"}
    if not isinstance(goal, Mapping) or len(set(goal) & set(keys)) != 1 or set(goal) - {*keys, "tolerance"}:
        raise TaskError(f"{where}: [mpc] goal must be a table with one of site, body or qpos (and optionally "
                        f"tolerance), e.g. goal = {{ site = \"fingertip\", tolerance = 0.02 }}; got {goal!r}")
    fields = {keys[k]: v for k, v in goal.items() if k in keys}
    if "tolerance" in goal:
        fields["goal_tolerance"] = goal["tolerance"]
    return fields


def check_defaults(values: Mapping[str, Any], section: str, where: str) -> dict[str, Any]:
    """Validate ``[planner]`` / ``[mpc]`` defaults now, so a bad one fails when the task is
    built and names its source."""
    config_class = {"planner": PlannerConfig, "mpc": MpcConfig}[section]
    if not isinstance(values, Mapping):
        raise TaskError(f"{where}: [{section}] must be a table, got {values!r}")
    if section == "mpc" and "goal" in values:
        values = {**{k: v for k, v in values.items() if k != "goal"}, **_goal_fields(values["goal"], where)}
    fields = {f.name for f in dataclasses.fields(config_class)}
    for key in values:
        if key not in fields:
            raise TaskError(f"{where}: unknown key {key!r} in [{section}]; allowed keys are {sorted(fields)}")
    try:
        config_class(**values)
    except HyperparameterError as exc:
        raise TaskError(f"{where}: [{section}] {exc}") from None
    return dict(values)
