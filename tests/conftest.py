"""Shared fixtures: bundled tasks and small planners, built once per test session.

Compilation dominates the run time on two CPU cores, so fixtures that compile are
session-scoped and tests reuse their shapes.
"""

import jax
import pytest

from mjx_mppi import Planner, PlannerConfig
from mjx_mppi import load_task


@pytest.fixture(scope="session")
def di_task():
    return load_task("double_integrator")


@pytest.fixture(scope="session")
def di_rollout(di_task):
    from mjx_mppi import make_rollout

    return make_rollout(di_task)


@pytest.fixture(scope="session")
def di_qp(di_task):
    from mjx_mppi.baselines import lqr_qp

    return lqr_qp(di_task)


@pytest.fixture(scope="session")
def small_config():
    return PlannerConfig(num_samples=64, iterations=5, temperature=1.0, sigma=0.3, step_size="mppi", seed=3)


@pytest.fixture(scope="session")
def small_planner(di_task, small_config):
    return Planner(di_task, small_config)


@pytest.fixture
def compile_counter():
    """Counts XLA backend compilations through JAX's own monitoring events."""
    events = []

    def listener(event, duration, **kwargs):
        if "backend_compile" in event:
            events.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    yield events
    jax.monitoring.unregister_event_duration_listener(listener)
