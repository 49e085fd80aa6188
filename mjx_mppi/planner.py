"""Multi-step MPPI as preconditioned gradient descent on the free energy (Algorithm 1).

The planner is a pair of pure functions in the style of optax: ``init(...) -> PlannerState``
and ``update(state) -> (state, IterationInfo)``; ``optimize(state)`` runs up to K updates with
the stationarity stopping rule ``||grad F_hat||_P <= tol`` (Theorem 1) inside one jitted
``while_loop``. Options that set shapes (sample count, K, logged samples, step-size policy)
are closed over; continuous hyperparameters (temperature, sigma, step size, tolerance) live in
the state as arrays, so they can be swept without recompiling.

Each update is "gradient estimate, then preconditioned step" (eq. pgd_sampled):
``theta <- theta - eta P grad_F_hat`` with ``grad_F_hat = -tau sum_j wbar_j score(u_j)``.
For the Gaussian family with ``P = Sigma/tau`` this is ``mu <- (1-eta) mu + eta sum_j wbar_j u_j``
(eq. relaxed_mppi_exact); ``eta = 1`` is classical MPPI.

Step-size policies (``PlannerConfig.step_size``):

- ``mppi``: eta = 1.
- ``fixed``: eta = ``PlannerConfig.eta``.
- ``lipschitz``: eta = 1 / L_Sigma, ``L_Sigma = 1 - tau / (tau + lambda_max(S^1/2 Q S^1/2))`` with
  S = Sigma and Q the Hessian of the cost through the rollout at the initial mean (appendix;
  exact when the cost is quadratic in u, a local value otherwise).
- ``diameter``: eta = 1 / max(1, D^2/4 - 1), Theorem 2's bound with D the Sigma^-1 diameter of
  the control box (which contains C).
- ``adaptive`` (beyond the paper): eta = 1 / L_hat each iteration with
  ``L_hat = ||I - Sigma^-1/2 Cov_hat Sigma^-1/2||`` from the weighted samples, clipped to
  ``[adaptive_min_step, adaptive_max_step]``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi import free_energy as fe
from mjx_mppi.errors import HyperparameterError, TaskError
from mjx_mppi.families import GaussianFamily
from mjx_mppi.rollout import NON_FINITE, make_rollout
from mjx_mppi.task import Task

STEP_SIZE_POLICIES = ("mppi", "fixed", "lipschitz", "diameter", "adaptive")

# Per-iteration status codes.
OK = 0
NO_FEASIBLE_SAMPLE = 1  # every sample infeasible: update skipped, mean unchanged
NON_FINITE_UPDATE = 2  # the step produced a non-finite mean: update skipped
STATUS_NAMES = {OK: "ok", NO_FEASIBLE_SAMPLE: "no feasible sample", NON_FINITE_UPDATE: "non-finite update"}

# Above this many decision variables the (m, m) tilted covariance is not formed for the
# optional curvature diagnostic (only the adaptive policy needs it); L_hat is then NaN.
_MAX_CURVATURE_DIAGNOSTIC_DIM = 512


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
    seed: PRNG seed.
    adaptive_min_step, adaptive_max_step: bounds on the adaptive step.
    logged_samples: M samples per iteration kept in the trace for recordings (0: no trace).
    curvature_diagnostic: report ``L_hat`` every iteration even when the step policy does not
    need it (an (m, m) covariance and eigendecomposition: measured +0.7 ms per iteration on
    an H100 at N = 1024, T = 20, so off by default; ``adaptive`` always computes it).
    shard_samples: split the N samples across all visible devices (``jax.devices()``, every
    host's after ``jax.distributed.initialize``) with a ``NamedSharding`` along N; the
    reductions over samples become cross-device. N must be a multiple of the device count.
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
    shard_samples: bool = False

    def __post_init__(self):
        def integer(name, minimum):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                raise HyperparameterError(f"{name} must be an integer >= {minimum}, got {value!r}")

        def positive(name, allow_zero=False):
            value = getattr(self, name)
            ok = not isinstance(value, bool) and isinstance(value, (int, float, np.floating)) and math.isfinite(value)
            if not ok or value < 0 or (value == 0 and not allow_zero):
                bound = ">= 0" if allow_zero else "> 0"
                raise HyperparameterError(f"{name} must be a finite number {bound}, got {value!r}")

        integer("num_samples", 2)
        integer("iterations", 1)
        integer("seed", 0)
        integer("logged_samples", 0)
        for flag in ("antithetic", "shard_samples", "curvature_diagnostic"):
            if not isinstance(getattr(self, flag), bool):
                raise HyperparameterError(f"{flag} must be true or false, got {getattr(self, flag)!r}")
        if self.antithetic and self.num_samples % 2:
            raise HyperparameterError(
                f"num_samples must be even with antithetic sampling (pairs mu +- eps), got "
                f"{self.num_samples}; use {self.num_samples + 1} or antithetic=False"
            )
        positive("temperature")
        positive("eta")
        positive("tolerance", allow_zero=True)
        positive("adaptive_min_step")
        positive("adaptive_max_step")
        if self.adaptive_min_step > self.adaptive_max_step:
            raise HyperparameterError(
                f"adaptive_min_step ({self.adaptive_min_step}) must not exceed adaptive_max_step "
                f"({self.adaptive_max_step})"
            )
        sigma = np.asarray(self.sigma, dtype=np.float64) if not isinstance(self.sigma, (bool, str)) else None
        if sigma is None or not np.isfinite(sigma).all() or (sigma <= 0).any():
            raise HyperparameterError(
                f"sigma must be a finite number > 0 (or an array of them, one per step and actuator), "
                f"got {self.sigma!r}"
            )
        if self.step_size not in STEP_SIZE_POLICIES:
            raise HyperparameterError(
                f"step_size must be one of {list(STEP_SIZE_POLICIES)}, got {self.step_size!r}"
            )

    @classmethod
    def for_task(cls, task: Task, **overrides) -> "PlannerConfig":
        """The task file's ``[planner]`` defaults, with keyword overrides (None = keep)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        for key in task.planner_defaults:
            if key not in fields:
                raise TaskError(
                    f"{task.source}: unknown key {key!r} in [planner]; allowed keys are {sorted(fields)}"
                )
        for key in overrides:
            if key not in fields:
                raise HyperparameterError(f"unknown planner option {key!r}; options are {sorted(fields)}")
        values = dict(task.planner_defaults)
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)


class Hyperparams(NamedTuple):
    """Continuous hyperparameters as arrays (sweepable without recompiling)."""

    temperature: jax.Array
    step_size: jax.Array  # eta for the constant policies
    tolerance: jax.Array
    adaptive_min_step: jax.Array
    adaptive_max_step: jax.Array


class PlannerState(NamedTuple):
    """Everything one planner update reads and writes.

    theta: family parameters (for the Gaussian family, the mean (T, nu)).
    family: the sampling family with its own hyperparameters (e.g. sigma).
    key: PRNG key, split once per update.
    qpos0 (nq,), qvel0 (nv,): the start state the rollouts begin at.
    best_controls (T, nu), best_cost (): the best feasible control sequence evaluated so far.
    iteration (): updates done.
    converged (): the last update met the stopping rule.
    """

    theta: Any
    family: Any
    hyper: Hyperparams
    key: jax.Array
    qpos0: jax.Array
    qvel0: jax.Array
    best_controls: jax.Array
    best_cost: jax.Array
    iteration: jax.Array
    converged: jax.Array


class IterationInfo(NamedTuple):
    """Diagnostics of one update (scalars unless noted), stacked with a leading K by ``optimize``.

    free_energy: F_hat; mean_cost: cost of the mean sampled around (inf if it is not finite);
    mean_feasible; best_sample_cost: best feasible sample cost this iteration (inf if none);
    grad_norm: ||grad F_hat||_P; ess; acceptance; step_size: eta used; lipschitz_estimate:
    L_hat from the tilted covariance (NaN unless the adaptive policy or
    ``curvature_diagnostic`` asks for it); non_finite_samples: samples
    whose rollout went non-finite (counted infeasible); status: see STATUS_NAMES;
    mean (T, nu): the mean before the update. The trace fields are empty arrays unless
    ``logged_samples > 0``: sample_positions (M, T+1, 3), sample_weights (M,),
    sample_feasible (M,), weights (N,), mean_positions (T+1, 3).
    """

    free_energy: jax.Array
    mean_cost: jax.Array
    mean_feasible: jax.Array
    best_sample_cost: jax.Array
    grad_norm: jax.Array
    ess: jax.Array
    acceptance: jax.Array
    step_size: jax.Array
    lipschitz_estimate: jax.Array
    non_finite_samples: jax.Array
    status: jax.Array
    mean: jax.Array
    sample_positions: jax.Array
    sample_weights: jax.Array
    sample_feasible: jax.Array
    weights: jax.Array
    mean_positions: jax.Array


class PlanResult(NamedTuple):
    """What ``Planner.plan`` returns, as numpy arrays on the host.

    controls (T, nu): the plan (the decision actuators' controls); cost: its cost; feasible;
    source: ``"mean"`` (the final mean) or ``"best_sample"`` (the best feasible sample seen);
    iterations: updates run; converged: the stopping rule was met; final_mean (T, nu);
    final_mean_cost; final_mean_feasible; body_pos (T+1, 3): the body's path under the plan;
    diagnostics: ``IterationInfo`` trimmed to
    ``iterations`` rows; state: the final ``PlannerState`` (to continue or warm-start).
    """

    controls: np.ndarray
    cost: float
    feasible: bool
    source: str
    iterations: int
    converged: bool
    final_mean: np.ndarray
    final_mean_cost: float
    final_mean_feasible: bool
    body_pos: np.ndarray
    diagnostics: IterationInfo
    state: PlannerState


class PlanChoice(NamedTuple):
    """The plan picked from a state (device arrays): controls (T, nu), cost, feasible,
    from_mean, body_pos (T+1, 3), and the final mean's cost and feasibility."""

    controls: jax.Array
    cost: jax.Array
    feasible: jax.Array
    from_mean: jax.Array
    body_pos: jax.Array
    mean_cost: jax.Array
    mean_feasible: jax.Array


def _tree_dot(a, b):
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _select_logged(key, weights, num_logged):
    """Indices of the M logged samples: the top-weighted half plus a random subset of the rest."""
    order = jnp.argsort(-weights)
    top = num_logged // 2
    rest = jax.random.choice(key, weights.shape[0] - top, (num_logged - top,), replace=False) + top
    return jnp.concatenate([order[:top], order[rest]])


def lipschitz_constant(hessian, sigma_sq, temperature):
    """``L_Sigma = 1 - tau / (tau + lambda_max(S^1/2 Q S^1/2))`` for a quadratic cost (appendix).

    hessian (m, m) is Q, the cost Hessian; sigma_sq (m,) the diagonal of Sigma. For
    ``Sigma = sigma^2 I`` this is the paper's ``1 - tau / (tau + sigma^2 lambda_max(Q))``.
    """
    root = jnp.sqrt(sigma_sq)
    lam = jnp.linalg.eigvalsh(root[:, None] * hessian * root[None, :])[-1]
    return 1.0 - temperature / (temperature + lam)


def diameter_lipschitz_bound(lower, upper, sigma_sq):
    """Theorem 2: ``L_Sigma <= max(1, D^2/4 - 1)`` with D the Sigma^-1 diameter of the box."""
    diameter_sq = float(np.sum((np.asarray(upper) - np.asarray(lower)) ** 2 / np.asarray(sigma_sq)))
    return max(1.0, diameter_sq / 4.0 - 1.0)


def curvature_estimate(weights, samples, sigma_sq):
    """``L_hat = ||I - Sigma^-1/2 Cov_hat Sigma^-1/2||`` from the tilted covariance estimate."""
    whitened = (samples / jnp.sqrt(sigma_sq)).reshape(samples.shape[0], -1)
    eig = jnp.linalg.eigvalsh(fe.tilted_covariance(weights, whitened))
    return jnp.maximum(jnp.abs(1.0 - eig[0]), jnp.abs(1.0 - eig[-1]))


class Planner:
    """Free-energy preconditioned gradient descent on a task (Algorithm 1).

    ``Planner(task, config)`` validates and closes over everything that sets shapes; the pure
    functions ``init``, ``update`` and ``optimize`` are jitted once. ``plan()`` is the host
    convenience that runs them and returns a ``PlanResult``.

    ``family`` replaces the default ``GaussianFamily`` (see ``mjx_mppi.families``).
    ``rollout`` replaces the MJX rollout with another batched, unjitted function
    ``(controls (N, T, nu), qpos0, qvel0) -> Rollout`` of the same dynamics (for example a
    hand-written JAX model of a linear scene, as the paper's figure script uses for speed).
    """

    def __init__(self, task: Task, config: PlannerConfig | None = None, *, family=None, rollout=None):
        if not isinstance(task, Task):
            raise TaskError(f"Planner needs a Task (from load_task or make_task), got {type(task).__name__}")
        config = config if config is not None else PlannerConfig.for_task(task)
        if not isinstance(config, PlannerConfig):
            raise HyperparameterError(f"config must be a PlannerConfig, got {type(config).__name__}")
        if config.logged_samples > config.num_samples:
            raise HyperparameterError(
                f"logged_samples ({config.logged_samples}) cannot exceed num_samples ({config.num_samples})"
            )
        sigma = np.asarray(config.sigma, dtype=np.float64)
        if sigma.ndim and sigma.shape not in ((task.horizon, task.nu), (task.nu,), (task.horizon, 1)):
            raise HyperparameterError(
                f"sigma has shape {sigma.shape}; expected a scalar, ({task.nu},) or "
                f"({task.horizon}, {task.nu}) for horizon {task.horizon} and {task.nu} decision actuators"
            )
        if config.step_size == "diameter":
            if task.control_bounds != "reject" or not np.isfinite(task.ctrl_lower).all() or not np.isfinite(
                task.ctrl_upper
            ).all():
                raise HyperparameterError(
                    "step_size='diameter' needs a bounded feasible set: finite ctrlrange on every decision "
                    "actuator and bounds.controls = 'reject'; use 'lipschitz', 'adaptive' or 'mppi'"
                )
        self._sample_sharding = None
        if config.shard_samples:
            devices = jax.devices()
            if config.num_samples % len(devices):
                raise HyperparameterError(
                    f"num_samples ({config.num_samples}) must be a multiple of the {len(devices)} devices "
                    "to shard samples across them; change num_samples or drop shard_samples"
                )
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.array(devices), ("samples",))
            self._sample_sharding = NamedSharding(mesh, PartitionSpec("samples"))
            # The state is replicated over the mesh from the start, as every update returns it:
            # a state on one device would make the second call of every program compile again.
            self._replicated = NamedSharding(mesh, PartitionSpec())
        self.task = task
        self.config = config
        self.family = family or GaussianFamily.make(sigma, task.horizon, task.nu, config.antithetic)
        if getattr(self.family, "antithetic", False) and config.num_samples % 2:
            raise HyperparameterError(
                f"num_samples must be even with an antithetic family (pairs mu +- eps), got {config.num_samples}"
            )
        self._batched = rollout if rollout is not None else make_rollout(task).batched
        self.rollout = jax.jit(self._batched)
        self.init = jax.jit(self._init, out_shardings=self._replicated) if config.shard_samples else jax.jit(self._init)
        self.update = jax.jit(self._update)
        self.optimize = jax.jit(self._optimize, static_argnames="num_iterations")
        self.choose = jax.jit(self._choose)
        self._constant_step: float | None = None
        self.lipschitz: float | None = None

    # -- step size -------------------------------------------------------------------------

    def cost_hessian(self, mean=None) -> np.ndarray:
        """Hessian (m, m) of the cost in the flattened controls at ``mean`` (default zeros).

        Central second differences of the batched rollout,
        ``Q_ij = [f(u+h_i e_i+h_j e_j) - f(u+h_i e_i-h_j e_j) - f(u-h_i e_i+h_j e_j) + f(u-h_i e_i-h_j e_j)] / (4 h_i h_j)``,
        which are exact (up to rounding) for a cost quadratic in u at any step h, and a local
        average otherwise. One batched rollout of 4 m^2 sequences: far cheaper to compile than
        differentiating through the MJX step (measured: 4 s against 19-50 s on 2 CPU cores).
        """
        task = self.task
        m = task.num_decisions
        mean = np.zeros(m) if mean is None else np.asarray(mean, np.float64).reshape(-1)
        width = np.tile(task.ctrl_upper - task.ctrl_lower, task.horizon)
        # Stay inside the control box (clip mode would otherwise flatten the cost).
        h = np.where(np.isfinite(width), np.minimum(1.0, 0.25 * width), 1.0)
        eye = np.eye(m) * h
        signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], np.float64)
        offsets = signs[:, 0, None, None, None] * eye[None, :, None, :] + signs[:, 1, None, None, None] * eye[None, None, :, :]
        batch = (mean + offsets).reshape(-1, task.horizon, task.nu)
        f = np.asarray(self.rollout(batch, task.qpos0, task.qvel0).cost, np.float64).reshape(4, m, m)
        hessian = (f[0] - f[1] - f[2] + f[3]) / (4.0 * h[:, None] * h[None, :])
        return 0.5 * (hessian + hessian.T)

    def constant_step_size(self, mean=None) -> float:
        """eta for the constant policies (``mppi``, ``fixed``, ``lipschitz``, ``diameter``)."""
        config, task = self.config, self.task
        # The metric of L_Sigma is the family's own sampling covariance (not config.sigma, which a
        # custom family need not use).
        theta = self.family.init(jnp.zeros((task.horizon, task.nu)) if mean is None else jnp.asarray(mean))
        sigma_sq = np.asarray(self.family.covariance(theta), np.float64).reshape(-1)
        if config.step_size == "fixed":
            return float(config.eta)
        if config.step_size == "lipschitz":
            hessian = self.cost_hessian(mean)
            if not np.isfinite(hessian).all() or np.linalg.eigvalsh(hessian)[-1] <= 0:
                raise HyperparameterError(
                    "step_size='lipschitz' needs a cost with finite, positive curvature in u at the initial "
                    "mean; use 'adaptive', 'fixed' or 'mppi' for this task"
                )
            self.lipschitz = float(lipschitz_constant(hessian, sigma_sq, config.temperature))
            return 1.0 / self.lipschitz
        if config.step_size == "diameter":
            lower = np.tile(task.ctrl_lower, task.horizon)
            upper = np.tile(task.ctrl_upper, task.horizon)
            self.lipschitz = diameter_lipschitz_bound(lower, upper, sigma_sq)
            return 1.0 / self.lipschitz
        return 1.0

    # -- pure functions --------------------------------------------------------------------

    def _init(self, mean, key, step_size, qpos0, qvel0) -> PlannerState:
        dtype = jnp.result_type(float)
        config = self.config
        hyper = Hyperparams(
            temperature=jnp.asarray(config.temperature, dtype),
            step_size=jnp.asarray(step_size, dtype),
            tolerance=jnp.asarray(config.tolerance, dtype),
            adaptive_min_step=jnp.asarray(config.adaptive_min_step, dtype),
            adaptive_max_step=jnp.asarray(config.adaptive_max_step, dtype),
        )
        mean = jnp.asarray(mean, dtype)
        return PlannerState(
            theta=self.family.init(mean),
            family=self.family,
            hyper=hyper,
            key=key,
            qpos0=jnp.asarray(qpos0, dtype),
            qvel0=jnp.asarray(qvel0, dtype),
            best_controls=mean,
            best_cost=jnp.asarray(jnp.inf, dtype),
            iteration=jnp.asarray(0, jnp.int32),
            converged=jnp.asarray(False),
        )

    def initial_state(self, mean=None, *, seed: int | None = None, qpos0=None, qvel0=None) -> PlannerState:
        """The planner state at iteration 0 (host helper around the jitted ``init``)."""
        task = self.task
        if mean is None:
            mean = np.zeros((task.horizon, task.nu))
        mean = np.asarray(mean, dtype=np.float64)
        if mean.shape != (task.horizon, task.nu) or not np.isfinite(mean).all():
            raise HyperparameterError(
                f"initial mean must be a finite array of shape ({task.horizon}, {task.nu}), got shape {mean.shape}"
            )
        if self._constant_step is None:
            self._constant_step = self.constant_step_size()
        key = jax.random.key(self.config.seed if seed is None else seed)
        return self.init(
            mean,
            key,
            self._constant_step,
            task.qpos0 if qpos0 is None else qpos0,
            task.qvel0 if qvel0 is None else qvel0,
        )

    def _update(self, state: PlannerState) -> tuple[PlannerState, IterationInfo]:
        config, family, hyper = self.config, state.family, state.hyper
        tau = hyper.temperature
        key, sample_key, log_key = jax.random.split(state.key, 3)
        mean = family.mean(state.theta)
        samples = family.sample(state.theta, sample_key, config.num_samples)
        if self._sample_sharding is None:
            # The mean rides along as one extra rollout: its cost is a diagnostic and a candidate plan.
            out = self._batched(jnp.concatenate([samples, mean[None]]), state.qpos0, state.qvel0)
            sample_out = jax.tree.map(lambda x: x[:-1], out)
            mean_out = jax.tree.map(lambda x: x[-1], out)
        else:
            # Only the rollouts are split across devices along N (N+1 would not divide). Their
            # results are gathered once, and everything after them (weights, gradient,
            # diagnostics: O(N m) work) runs replicated on every device: one all-gather instead
            # of a cross-device reduction per sum. Measured on two CPU devices (Dubins, N =
            # 1024, two runs each): one update 21.5 -> 19.4 ms; inside the K-loop no change.
            split = jax.lax.with_sharding_constraint(samples, self._sample_sharding)
            sample_out = jax.lax.with_sharding_constraint(self._batched(split, state.qpos0, state.qvel0), self._replicated)
            mean_out = jax.tree.map(lambda x: x[0], self._batched(mean[None], state.qpos0, state.qvel0))
        cost, feasible = sample_out.cost, sample_out.feasible
        mean_cost, mean_feasible = mean_out.cost, mean_out.feasible

        log_w = fe.log_weights(cost, feasible, tau)
        weights = fe.normalized_weights(log_w)
        any_feasible = jnp.any(feasible)
        grad = fe.gradient(weights, family.score(state.theta, samples), tau)
        direction = family.precondition(state.theta, grad, tau)  # P grad
        grad_norm = jnp.sqrt(jnp.maximum(_tree_dot(grad, direction), 0.0))

        sigma_sq = family.covariance(state.theta)
        if config.step_size == "adaptive" or (config.curvature_diagnostic and mean.size <= _MAX_CURVATURE_DIAGNOSTIC_DIM):
            lipschitz_estimate = curvature_estimate(weights, samples, sigma_sq)
        else:
            lipschitz_estimate = jnp.asarray(jnp.nan, cost.dtype)
        if config.step_size == "adaptive":
            step_size = jnp.clip(1.0 / lipschitz_estimate, hyper.adaptive_min_step, hyper.adaptive_max_step)
        else:
            step_size = hyper.step_size

        stepped = jax.tree.map(lambda t, d: t - step_size * d, state.theta, direction)  # eq. (pgd_sampled)
        finite_step = jnp.all(jnp.array([jnp.isfinite(x).all() for x in jax.tree.leaves(stepped)]))
        accept = any_feasible & finite_step
        theta = jax.tree.map(lambda new, old: jnp.where(accept, new, old), stepped, state.theta)
        status = jnp.where(any_feasible, jnp.where(finite_step, OK, NON_FINITE_UPDATE), NO_FEASIBLE_SAMPLE)

        masked = jnp.where(feasible, cost, jnp.inf)
        best = jnp.argmin(masked)
        best_sample_cost = masked[best]
        candidates = jnp.stack([best_sample_cost, jnp.where(mean_feasible, mean_cost, jnp.inf), state.best_cost])
        which = jnp.argmin(candidates)
        best_controls = jnp.stack([samples[best], mean, state.best_controls])[which]

        if config.logged_samples:
            idx = _select_logged(log_key, weights, config.logged_samples)
            trace = (sample_out.body_pos[idx], weights[idx], feasible[idx], weights, mean_out.body_pos)
        else:
            empty = jnp.zeros((0,), cost.dtype)
            trace = (empty, empty, jnp.zeros((0,), bool), empty, empty)

        info = IterationInfo(
            free_energy=fe.free_energy(log_w, tau),
            mean_cost=mean_cost,
            mean_feasible=mean_feasible,
            best_sample_cost=best_sample_cost,
            grad_norm=grad_norm,
            ess=fe.effective_sample_size(weights),
            acceptance=fe.acceptance_rate(feasible),
            step_size=step_size,
            lipschitz_estimate=lipschitz_estimate,
            non_finite_samples=jnp.sum((sample_out.violation & NON_FINITE) != 0).astype(jnp.int32),
            status=status.astype(jnp.int32),
            mean=mean,
            sample_positions=trace[0],
            sample_weights=trace[1],
            sample_feasible=trace[2],
            weights=trace[3],
            mean_positions=trace[4],
        )
        new_state = state._replace(
            theta=theta,
            key=key,
            best_controls=best_controls,
            best_cost=candidates[which],
            iteration=state.iteration + 1,
            converged=any_feasible & (grad_norm <= hyper.tolerance),
        )
        return new_state, info

    def _optimize(self, state: PlannerState, num_iterations=None, max_steps=None) -> tuple[PlannerState, IterationInfo]:
        """Up to ``num_iterations`` (static, default K) updates, stopping once the rule is met.

        ``max_steps`` (traced, <= num_iterations) stops earlier without recompiling, so a long
        plan can run in equal chunks with host work (progress, recording) between them.
        Returns the final state and the per-iteration diagnostics, (num_iterations, ...)
        arrays of which the first ``state.iteration - start`` rows are filled (the rest zero).
        """
        limit = self.config.iterations if num_iterations is None else num_iterations
        steps = limit if max_steps is None else jnp.minimum(max_steps, limit)
        _, info_shape = jax.eval_shape(self._update, state)
        buffer = jax.tree.map(lambda s: jnp.zeros((limit, *s.shape), s.dtype), info_shape)
        start = state.iteration

        def cond(carry):
            state, _ = carry
            return (state.iteration - start < steps) & ~state.converged

        def body(carry):
            state, buffer = carry
            row = state.iteration - start
            state, info = self._update(state)
            buffer = jax.tree.map(lambda b, x: b.at[row].set(x), buffer, info)
            return state, buffer

        state = state._replace(converged=jnp.asarray(False))
        return jax.lax.while_loop(cond, body, (state, buffer))

    def run_chunks(self, state: PlannerState, *, chunk: int = 100, iterations: int | None = None):
        """Generator over ``optimize`` in chunks of at most ``chunk`` iterations (one compile).

        Yields ``(state, diagnostics)`` per chunk with diagnostics trimmed to the rows run;
        stops at ``iterations`` (default K) total or when the stopping rule is met. The result
        is bitwise that of one ``optimize`` call: the PRNG key lives in the state.
        """
        total = self.config.iterations if iterations is None else iterations
        chunk = max(1, min(chunk, total))
        done = 0
        while done < total:
            start = int(state.iteration)
            state, diagnostics = self.optimize(state, num_iterations=chunk, max_steps=min(chunk, total - done))
            ran = int(state.iteration) - start
            done += ran
            yield state, jax.tree.map(lambda x: np.asarray(x)[:ran], diagnostics)
            if bool(state.converged):
                return

    # -- host convenience ------------------------------------------------------------------

    def _choose(self, state: PlannerState) -> "PlanChoice":
        """Pick the plan (traceable): the final mean if feasible and no worse than the best
        feasible sample seen, else that sample; the mean, flagged infeasible, if neither is."""
        mean = self.family.mean(state.theta)
        out = self._batched(jnp.stack([mean, state.best_controls]), state.qpos0, state.qvel0)
        mean_cost, mean_feasible = out.cost[0], out.feasible[0]
        use_mean = (mean_feasible & (mean_cost <= state.best_cost)) | ~jnp.isfinite(state.best_cost)
        pick = jnp.where(use_mean, 0, 1)
        return PlanChoice(
            controls=jnp.where(use_mean, mean, state.best_controls),
            cost=jnp.where(use_mean, mean_cost, state.best_cost),
            feasible=jnp.where(use_mean, mean_feasible, True),
            from_mean=use_mean,
            body_pos=out.body_pos[pick],
            mean_cost=mean_cost,
            mean_feasible=mean_feasible,
        )

    def finalize(self, state: PlannerState, diagnostics: IterationInfo, iterations: int, choice: "PlanChoice | None" = None) -> PlanResult:
        """The host ``PlanResult`` of a finished run (see ``_choose`` for which plan).

        ``choice``: ``self.choose(state)`` if the caller computed it already; ``iterations``
        may be a device scalar. All device values are fetched in one transfer.
        """
        choice = self.choose(state) if choice is None else choice
        choice, diagnostics, converged, final_mean, iterations = jax.device_get(
            (choice, diagnostics, state.converged, self.family.mean(state.theta), iterations)
        )
        iterations = int(iterations)
        return PlanResult(
            controls=np.asarray(choice.controls),
            cost=float(choice.cost),
            feasible=bool(choice.feasible),
            source="mean" if bool(choice.from_mean) else "best_sample",
            iterations=iterations,
            converged=bool(converged),
            final_mean=np.asarray(final_mean),
            final_mean_cost=float(choice.mean_cost),
            final_mean_feasible=bool(choice.mean_feasible),
            body_pos=np.asarray(choice.body_pos),
            diagnostics=jax.tree.map(lambda x: np.asarray(x)[:iterations], diagnostics),
            state=state,
        )

    def plan(self, mean=None, *, seed: int | None = None, state: PlannerState | None = None) -> PlanResult:
        """Run up to K iterations from ``mean`` (default zeros) or from a given ``state``."""
        if state is None:
            state = self.initial_state(mean, seed=seed)
        start = int(state.iteration)
        state, diagnostics = self.optimize(state)
        return self.finalize(state, diagnostics, int(state.iteration) - start)

    def full_controls(self, controls) -> np.ndarray:
        """Decision controls (T, nu) -> the full ctrl vector per step (T, model.nu)."""
        task = self.task
        full = np.tile(task.ctrl_fixed, (len(controls), 1))
        full[:, task.decision_actuators] = np.asarray(controls)
        return full
