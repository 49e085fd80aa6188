"""The planner's data: its state, per-iteration diagnostics, the chosen plan, host results.

Device-side types (``PlannerState``, ``IterationInfo``, ``PlanChoice``, ``StepInfo``) are
NamedTuples of arrays, read and returned by jitted code; ``PlanResult`` is the host (numpy)
form of a finished run. Status codes
report faults inside jitted code instead of raising (MJPC's treatment of diverged rollouts).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# Per-iteration status codes.
OK = 0
NO_FEASIBLE_SAMPLE = 1  # every sample infeasible: update skipped, mean unchanged
NON_FINITE_UPDATE = 2  # the step produced a non-finite mean: update skipped
STATUS_NAMES = {
    OK: "ok",
    NO_FEASIBLE_SAMPLE: "no feasible sample",
    NON_FINITE_UPDATE: "non-finite update",
}


class Hyperparams(NamedTuple):
    """Continuous hyperparameters as arrays (sweepable without recompiling): the temperature
    tau, the constant step eta the algorithm computed once (``Algorithm.constant_step``), the
    stopping rule's tolerance, and ``rule``, the algorithm's own (``Algorithm.hyperparams``:
    e.g. ``MPPI``'s adaptive step bounds; ``()`` for a rule without any)."""

    temperature: jax.Array
    step_size: jax.Array
    tolerance: jax.Array
    rule: Any = ()


class PlannerState(NamedTuple):
    """Everything one planner update reads and writes.

    theta: family parameters (for the Gaussian family, the mean (T, nu); with spline knots,
    ``SamplingConfig.knots``, the mean of the knots (K, nu), the controls being ``B k``).
    family: the sampling family with its own hyperparameters (e.g. sigma).
    key: PRNG key, split once per update.
    qpos0 (nq,), qvel0 (nv,): the start state the rollouts begin at.
    params: the task's run-time parameters (``Task.params``: name -> array), read by the cost
    and the rollout (mocap poses); replace them (``Planner.with_params``) between MPC steps
    to move a goal or change a weight without recompiling.
    best_controls (T, nu) (knots (K, nu) with a spline), best_cost (): the best feasible
    decision evaluated so far.
    iteration (): updates done.
    converged (): the last update met the stopping rule.
    """

    theta: Any
    family: Any
    hyper: Hyperparams
    key: jax.Array
    qpos0: jax.Array
    qvel0: jax.Array
    params: Any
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
    ``curvature_diagnostic`` asks for it); infeasible_samples (6,): samples infeasible for each
    cause, in the order of ``rollout.VIOLATION_NAMES`` (control bound, state bound, non-finite
    state, collision, Warp buffer overflow, task constraint; a sample may count under several);
    status: see STATUS_NAMES;
    mean (T, nu): the mean before the update. The trace fields are empty arrays unless
    ``logged_samples > 0``: sample_positions (M, T+1, 3), sample_weights (M,),
    sample_feasible (M,), weights (N,), mean_positions (T+1, 3), and the P traced sites' and
    bodies' paths (``Rollout.traced_pos``): sample_traced (M, T+1, P, 3), mean_traced (T+1, P, 3).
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
    infeasible_samples: jax.Array
    status: jax.Array
    mean: jax.Array
    sample_positions: jax.Array
    sample_weights: jax.Array
    sample_feasible: jax.Array
    weights: jax.Array
    mean_positions: jax.Array
    sample_traced: jax.Array
    mean_traced: jax.Array


def iteration_info(**fields) -> IterationInfo:
    """An ``IterationInfo`` of host arrays from the fields given (K iterations, each field
    with its leading K axis); the others are filled as the planner leaves them when not
    computed: NaN ``lipschitz_estimate``, zero ``infeasible_samples``, ``mean_feasible`` True
    and empty trace fields. For synthetic runs fed to a ``Recorder`` (tests, screenshots)."""
    import numpy as np

    k = len(np.atleast_1d(fields["free_energy"]))
    empty = np.zeros((k, 0))
    defaults = dict(
        mean_feasible=np.ones(k, bool),
        lipschitz_estimate=np.full(k, np.nan),
        infeasible_samples=np.zeros((k, 6), np.int32),
        sample_positions=empty,
        sample_weights=empty,
        sample_feasible=empty,
        weights=empty,
        mean_positions=empty,
        sample_traced=empty,
        mean_traced=empty,
    )
    unknown = set(fields) - set(IterationInfo._fields)
    if unknown:
        raise TypeError(f"IterationInfo has no fields {sorted(unknown)}")
    return IterationInfo(**{**defaults, **{k_: np.asarray(v) for k_, v in fields.items()}})


class PlanChoice(NamedTuple):
    """The plan picked from a state (device arrays): controls (T, nu), cost, feasible,
    from_mean, body_pos (T+1, 3), qpos (T+1, nq) its states; the final mean (T, nu) with its
    cost and feasibility; and best_cost, the cost of the best feasible sample evaluated in the run
    (inf if none), which
    ``plan_choice="best"`` may apply and every summary reports beside the mean's. best_controls
    (T, nu), best_body_pos, best_qpos: that candidate's plan and path (the best feasible of the
    run: a sample or the mean; the initial mean with best_cost inf where none was feasible), the
    fallback an MPC loop may apply where the plan is infeasible (``MpcConfig.on_infeasible``).
    mean_violation: the final mean's violation bits (``sim.VIOLATION_NAMES``; 0 if feasible)."""

    controls: jax.Array
    cost: jax.Array
    feasible: jax.Array
    from_mean: jax.Array
    body_pos: jax.Array
    qpos: jax.Array
    mean: jax.Array
    mean_cost: jax.Array
    mean_feasible: jax.Array
    best_cost: jax.Array
    best_controls: jax.Array
    best_body_pos: jax.Array
    best_qpos: jax.Array
    mean_violation: jax.Array


class StepInfo(NamedTuple):
    """One finished run of the K-loop (device arrays): the plan chosen, the diagnostics
    (K, ...) of which the first ``iterations`` rows are filled, and whether the stopping rule
    was met."""

    choice: PlanChoice
    diagnostics: IterationInfo
    iterations: jax.Array
    converged: jax.Array


class PlanResult(NamedTuple):
    """A finished run on the host, as numpy (``Planner.result``).

    controls (T, nu): the plan (the decision actuators' controls); cost: its cost; feasible;
    source: ``"mean"`` (the final mean), or under ``plan_choice="best"`` the best feasible
    candidate evaluated: ``"best_sample"`` (a sample) or ``"earlier_mean"`` (the mean of an
    earlier iteration, which the planner also evaluates); best_cost: that candidate's cost (inf
    if none); best_sample_cost: the best feasible sample's cost over the run (inf if none; a
    sample, never a mean);
    iterations: updates run; converged: the stopping rule was met; final_mean (T, nu);
    final_mean_cost; final_mean_feasible; body_pos (T+1, 3): the body's path under the plan;
    qpos (T+1, nq): the plan's states (as rolled out); diagnostics: ``IterationInfo`` trimmed
    to ``iterations`` rows; state: the ``PlannerState`` after the run (to continue, or
    warm-started after an MPC step). best_controls, best_body_pos, best_qpos: the best feasible
    candidate of the run (``PlanChoice``); mean_violation: the final mean's violation bits.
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
    qpos: np.ndarray
    best_sample_cost: float
    diagnostics: IterationInfo
    state: Any
    best_cost: float = np.inf
    best_controls: np.ndarray | None = None
    best_body_pos: np.ndarray | None = None
    best_qpos: np.ndarray | None = None
    mean_violation: int = 0

    @property
    def updates_applied(self) -> int:
        """The iterations whose update was applied (status ok); the other ``iterations`` were
        skipped (no feasible sample, or a non-finite step), leaving the family as it was."""
        return int(np.sum(np.asarray(self.diagnostics.status) == OK))

    @classmethod
    def from_step(cls, info: StepInfo, state) -> PlanResult:
        """The host form of ``info`` (one device transfer); ``state`` is kept as it is."""
        info = jax.device_get(info)
        choice, iterations = info.choice, int(info.iterations)
        samples = np.asarray(info.diagnostics.best_sample_cost)[:iterations]
        best_sample = float(np.min(samples)) if iterations else float("inf")
        best = float(choice.best_cost)
        source = (
            "mean"
            if bool(choice.from_mean)
            else "best_sample"
            if best == best_sample
            else "earlier_mean"
        )
        return cls(
            controls=np.asarray(choice.controls),
            cost=float(choice.cost),
            feasible=bool(choice.feasible),
            source=source,
            iterations=iterations,
            converged=bool(info.converged),
            final_mean=np.asarray(choice.mean),
            final_mean_cost=float(choice.mean_cost),
            final_mean_feasible=bool(choice.mean_feasible),
            body_pos=np.asarray(choice.body_pos),
            qpos=np.asarray(choice.qpos),
            best_sample_cost=best_sample,
            best_cost=best,
            diagnostics=jax.tree.map(lambda x: np.asarray(x)[:iterations], info.diagnostics),
            state=state,
            best_controls=np.asarray(choice.best_controls),
            best_body_pos=np.asarray(choice.best_body_pos),
            best_qpos=np.asarray(choice.best_qpos),
            mean_violation=int(choice.mean_violation),
        )


def _select_logged(key, weights, num_logged):
    """Indices (M,) of the logged samples: the top-weighted half plus a random subset of the
    rest."""
    order = jnp.argsort(-weights)
    top = num_logged // 2
    rest = jax.random.choice(key, weights.shape[0] - top, (num_logged - top,), replace=False) + top
    return jnp.concatenate([order[:top], order[rest]])


def _traced(out, dtype):
    """``out.traced_pos``, or no traced object (P = 0) from a rollout that provides none."""
    return (
        out.traced_pos
        if out.traced_pos is not None
        else jnp.zeros((*out.body_pos.shape[:-1], 0, 3), dtype)
    )


def logged_trace(num_logged: int, key, weights, sample_out, feasible, mean_out) -> dict:
    """The recording fields of ``IterationInfo`` for ``num_logged`` samples (empty arrays when
    0): weights (N,), feasible (N,), the samples' ``Rollout`` and the mean's."""
    if num_logged:
        idx = _select_logged(key, weights, num_logged)
        return dict(
            sample_positions=sample_out.body_pos[idx],
            sample_weights=weights[idx],
            sample_feasible=feasible[idx],
            weights=weights,
            mean_positions=mean_out.body_pos,
            sample_traced=_traced(sample_out, weights.dtype)[idx],
            mean_traced=_traced(mean_out, weights.dtype),
        )
    empty = jnp.zeros((0,), weights.dtype)
    return dict(
        sample_positions=empty,
        sample_weights=empty,
        sample_feasible=jnp.zeros((0,), bool),
        weights=empty,
        mean_positions=empty,
        sample_traced=empty,
        mean_traced=empty,
    )
