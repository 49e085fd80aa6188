"""0.1's names keep working for one release, each use warning (DeprecationWarning) with the new
name; a new algorithm is one class and one registration, chosen by name like the built-in ones."""

from __future__ import annotations

import dataclasses
import importlib
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import mjx_mppi
from mjx_mppi import MPPI, HyperparameterError, Planner, SamplingConfig, Settings, load_task

# The 0.1 top level's __all__ that 0.2 moved, and where each lives now.
MOVED_0_1 = {
    "ALGORITHMS": None,
    "AdaptiveGaussianFamily": "mjx_mppi.core.DiagonalGaussianFamily",
    "GaussianFamily": "mjx_mppi.core.GaussianFamily",
    "LogNormalMixtureFamily": "mjx_mppi.core.LogNormalMixtureFamily",
    "MjxFlagWarning": "mjx_mppi.tasks.MjxFlagWarning",
    "ModelWarning": "mjx_mppi.tasks.ModelWarning",
    "Rollout": "mjx_mppi.sim.Rollout",
    "STATUS_NAMES": "mjx_mppi.core.STATUS_NAMES",
    "STEP_SIZE_POLICIES": "mjx_mppi.core.STEP_SIZE_POLICIES",
    "make_rollout": "mjx_mppi.sim.make_rollout",
    "models_dir": "mjx_mppi.tasks.models_dir",
}
# The flat modules the 0.1 README named, and a name read from each.
MODULES_0_1 = {
    "mjx_mppi.record": ("Recorder", "mjx_mppi.recording.Recorder"),
    "mjx_mppi.record_read": ("executed_path", "mjx_mppi.recording.executed_path"),
    "mjx_mppi.randomize": ("variant_models", "mjx_mppi.tasks.variant_models"),
    "mjx_mppi.model_check": ("WARP_SIMULATES", "mjx_mppi.tasks.WARP_SIMULATES"),
    "mjx_mppi.families": ("LogNormalMixtureFamily", "mjx_mppi.core.LogNormalMixtureFamily"),
}


def _new(dotted: str):
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("name", sorted(MOVED_0_1))
def test_a_moved_top_level_name_warns_and_is_the_new_object(name):
    with pytest.warns(
        DeprecationWarning, match=rf"mjx_mppi.{name} is deprecated since mjx_mppi 0.2.*use "
    ):
        value = getattr(mjx_mppi, name)
    if name == "ALGORITHMS":
        assert value == ("mppi", "cov-adapt", "cem", "predictive")
    else:
        assert value is _new(MOVED_0_1[name])
    assert name not in mjx_mppi.__all__
    assert "PlannerConfig" not in mjx_mppi.__all__  # reachable (and warning), not advertised


@pytest.mark.parametrize("module", sorted(MODULES_0_1))
def test_a_0_1_module_warns_for_each_name_and_gives_the_new_object(module):
    name, new = MODULES_0_1[module]
    old = importlib.import_module(module)
    with pytest.warns(
        DeprecationWarning,
        match=rf"{module}.{name} is deprecated since mjx_mppi 0.2 .*; use {new}$",
    ):
        value = getattr(old, name)
    assert value is _new(new)


def test_planner_config_warns_and_plans_as_the_three_configs_do():
    task = load_task("double_integrator", horizon=4)
    with pytest.warns(DeprecationWarning, match="mjx_mppi.PlannerConfig is deprecated"):
        old = mjx_mppi.PlannerConfig(num_samples=16, iterations=2, sigma=0.3, seed=3)
    planner = Planner(task, old)
    new = Planner(task, MPPI(sigma=0.3), SamplingConfig(num_samples=16, iterations=2, seed=3))
    assert (planner.algorithm, planner.sampling, planner.execution) == (
        new.algorithm,
        new.sampling,
        new.execution,
    )
    # Equal configs on one task are one planner: the same programs, the same plans (not rerun
    # here: two compilations of the same planner).
    with (
        pytest.warns(DeprecationWarning),
        pytest.raises(HyperparameterError, match="num_samples must be even"),
    ):
        mjx_mppi.PlannerConfig(num_samples=7)


def test_the_library_itself_uses_no_deprecated_name():
    """Every public name of 0.2 resolves without a warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for package in (
            "mjx_mppi",
            "mjx_mppi.tasks",
            "mjx_mppi.sim",
            "mjx_mppi.core",
            "mjx_mppi.baselines",
        ):
            module = importlib.import_module(package)
            for name in module.__all__:
                getattr(module, name)


# -- a new algorithm: one class and one registration -------------------------------------------


@dataclasses.dataclass(frozen=True)
class HalfwayToBest(MPPI):
    """A toy rule: the mean moves half way to the cheapest feasible sample (mixing the
    predictive-sampling jump with the old mean); its own hyperparameter is the fraction."""

    name = "halfway"
    fraction: float = 0.5

    def update(self, theta, family, batch, hyper):
        from mjx_mppi.core import RuleStep

        best = jnp.argmin(jnp.where(batch.feasible, batch.cost, jnp.inf))
        weights = jnp.zeros_like(batch.cost).at[best].set(1.0)
        mean = theta + self.fraction * (
            batch.samples[best] - theta
        )  # theta: the Gaussian's mean (T, nu)
        return RuleStep(mean, weights, jnp.linalg.norm(mean - theta), jnp.asarray(1.0))


def test_a_registered_toy_rule_is_chosen_by_name_and_steps_as_written():
    from mjx_mppi.core import algorithm_names, register_algorithm

    register_algorithm(HalfwayToBest)
    assert "halfway" in algorithm_names()
    task = load_task("double_integrator", horizon=4)
    settings = Settings().replace(
        algorithm="halfway",
        fraction=0.25,
        num_samples=8,
        iterations=1,
        sigma=0.05,
        logged_samples=8,
    )
    assert settings.algorithm == HalfwayToBest(fraction=0.25, sigma=0.05)
    moved = {}
    for fraction in (1.0, 0.25):
        planner = settings.replace(fraction=fraction).planner(task)
        state = planner.init(seed=0)
        after, info = planner.update(state)
        assert np.count_nonzero(np.asarray(info.weights)) == 1  # the rule's own weights: one sample
        moved[fraction] = np.asarray(after.theta) - np.asarray(state.theta)
    # The update as written: the same samples (seed 0), a quarter of the way to the best one.
    assert np.abs(moved[1.0]).max() > 1e-3
    np.testing.assert_allclose(moved[0.25], 0.25 * moved[1.0], rtol=1e-5, atol=1e-7)
    with pytest.raises(HyperparameterError, match="exists already"):
        register_algorithm(
            dataclasses.make_dataclass(
                "Other", [], bases=(MPPI,), namespace={"name": "halfway"}, frozen=True
            )
        )
