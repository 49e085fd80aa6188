"""What an update rule is: a value holding its hyperparameters and its pure update.

An algorithm is a frozen dataclass (optax's ``GradientTransformation``, hydrax's controller
classes): its fields are its hyperparameters, validated on construction; ``update`` is pure and
traced inside the planner's compiled loop. The planner does everything the rules share:
sampling from the family, the rollouts, the Gibbs weights, the free-energy estimate, the
stopping rule, the guard that skips an update without a feasible sample or with a non-finite
result, the plan choice and the diagnostics. A rule decides two things: the weights it puts on
the samples and how theta moves (docs/algorithms.md writes out each built-in one).

- Host side, once per planner: ``make_family`` (the sampling family the rule steps),
  ``check_family`` (refuse a family given by the user that the rule cannot step),
  ``check_task``, ``constant_step`` (eta from the paper's step-size rules) and ``hyperparams``
  (the rule's own continuous hyperparameters as arrays in the planner state, so sweeping them
  compiles nothing).
- Traced, per iteration: ``update(theta, family, batch, hyper) -> RuleStep``.

A new rule is a subclass in a file of its own and one line in ``_registry.py`` (or
``register_algorithm`` for a rule outside the package).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, NamedTuple

import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core._config import STEP_SIZE_POLICIES


class Batch(NamedTuple):
    """One iteration's evaluated samples, what a rule's ``update`` reads (arrays, traced).

    samples (N, K, nu): the decisions sampled (K = the horizon, or the spline knots);
    cost (N,), feasible (N,): their cost and membership of C; gibbs (N,): the self-normalised
    weights ``wbar_j ∝ exp(-f0(u_j)/tau) 1_C(u_j)`` (eq. pgd_weights), all zero when no sample
    is feasible; mean_cost (), mean_feasible (): the mean's own rollout; lipschitz_estimate ():
    ``L_hat`` of the Gibbs-tilted covariance (NaN unless the rule's ``needs_curvature`` or the
    curvature diagnostic asked for it).
    """

    samples: Any
    cost: Any
    feasible: Any
    gibbs: Any
    mean_cost: Any
    mean_feasible: Any
    lipschitz_estimate: Any


class RuleStep(NamedTuple):
    """What a rule's ``update`` returns: the new theta (before the planner's guard), the
    weights (N,) it put on the samples (ESS and recordings read them), ``grad_norm``
    ``||g||_P`` of the direction it stepped along (the stopping rule compares it with the
    tolerance) and the step size it used."""

    theta: Any
    weights: Any
    grad_norm: Any
    step_size: Any


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """Base of the update rules: the temperature and the initial sampling spread they share.

    temperature: tau > 0 of the free energy ``F = -tau log E[exp(-f0/tau) 1_C]``; every rule
    reports ``F_hat`` with it (for rules that weight otherwise it is only the diagnostic's).
    sigma: sampling standard deviation > 0, a scalar or one per (decision step, actuator):
    the family's fixed sigma, or where a rule learns sigma, its start.
    """

    name: ClassVar[str] = "algorithm"
    step_size_policies: ClassVar[tuple[str, ...]] = ("mppi",)
    needs_curvature: ClassVar[bool] = False

    temperature: float = 1.0
    sigma: Any = 1.0

    def __post_init__(self):
        """Validate the shared fields (``HyperparameterError`` naming them)."""
        validate.finite("temperature", self.temperature, positive=True)
        check_spread("sigma", self.sigma)

    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        """The names of this rule's hyperparameters (its fields)."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @property
    def step_policy(self) -> str:
        """The step-size policy it steps with (``STEP_SIZE_POLICIES``): the unit step unless the
        rule has a ``step_size`` option."""
        return "mppi"

    @property
    def family_name(self) -> str:
        """The family it samples (``FAMILIES``): a Gaussian unless the rule has a ``family``
        option."""
        return "gaussian"

    def options(self) -> dict[str, Any]:
        """The hyperparameters as a flat mapping (a task file's ``[planner]`` names)."""
        return {name: getattr(self, name) for name in self.option_names()}

    def check_dtype(self, dtype) -> None:
        """Refuse a continuous hyperparameter that over- or underflows in ``dtype``, the float
        dtype the planner computes in: the scalars as they are, sigma through sigma^2 (the
        variance; the score divides by it). ``HyperparameterError`` naming the field and range."""
        for name in self.option_names():
            value = getattr(self, name)
            if name == "sigma" or name.startswith("sigma_"):
                for element in np.unique(
                    np.asarray(value if value is not None else [], np.float64)
                ):
                    validate.representable(name, element, dtype, power=2)
            elif validate.is_number(value):
                validate.representable(name, value, dtype)

    def sigma_array(self, steps: int, nu: int) -> np.ndarray:
        """``sigma`` checked against ``steps`` decision steps (the horizon, or the knots) and nu
        decision actuators: a scalar, (nu,), (steps, 1) or (steps, nu)."""
        sigma = np.asarray(self.sigma, dtype=np.float64)
        if sigma.ndim and sigma.shape not in ((steps, nu), (nu,), (steps, 1)):
            raise HyperparameterError(
                f"sigma has shape {sigma.shape}; expected a scalar, ({nu},) or ({steps}, {nu}) "
                f"for {steps} decision steps (the horizon, or the knots) and {nu} decision "
                "actuators"
            )
        return sigma

    # -- host side, once per planner ---------------------------------------------------------

    def make_family(self, sigma: np.ndarray, steps: int, nu: int, antithetic: bool):
        """The sampling family this rule steps, over ``steps`` decision steps and nu actuators,
        starting at ``sigma`` (``sigma_array``'s)."""
        raise NotImplementedError

    def check_family(self, family) -> None:
        """Refuse (``HyperparameterError``) a family given to the planner that this rule cannot
        step; every family has the interface of ``mjx_mppi.core.GaussianFamily``."""

    def check_task(self, task) -> None:
        """Refuse (``HyperparameterError``) a task this rule's settings cannot plan on, before
        anything is compiled."""

    def constant_step(self, rules) -> tuple[float, float | None]:
        """(eta, L_Sigma or None): the step size every iteration starts from, computed once per
        planner. ``rules`` (``mjx_mppi.core._step_size.StepRules``) evaluates the paper's rules
        on the planner's task and family; the default is the unit step."""
        return 1.0, None

    def hyperparams(self, dtype) -> Any:
        """The rule's own continuous hyperparameters as arrays of ``dtype`` (a pytree; ``()``
        when it has none), kept in ``PlannerState.hyper.rule``."""
        return ()

    # -- traced, per iteration -----------------------------------------------------------------

    def update(self, theta, family, batch: Batch, hyper) -> RuleStep:
        """One update of theta from the iteration's ``Batch`` (``hyper``: the state's
        ``Hyperparams``, its ``rule`` field this rule's ``hyperparams``)."""
        raise NotImplementedError


def check_spread(name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array of finite numbers > 0 (``HyperparameterError`` otherwise)."""
    array = validate.real_array(value)
    if array is None or not np.isfinite(array).all() or (array <= 0).any():
        raise HyperparameterError(
            f"{name} must be a finite number > 0 (or an array of them, one per step and actuator), "
            f"got {value!r}"
        )
    return array


def check_step_policy(algorithm: Algorithm, policy: Any) -> None:
    """``policy`` is one of the step-size policies ``algorithm`` takes."""
    validate.one_of("step_size", policy, STEP_SIZE_POLICIES)
    if policy not in algorithm.step_size_policies:
        raise HyperparameterError(
            f"step_size={policy!r} does not apply to algorithm={algorithm.name!r}; "
            f"use one of {list(algorithm.step_size_policies)}"
        )
