"""``backend = "auto"`` (the default): which MJX backend a planner steps with, and why.

On this CPU every bundled task gets MJX-JAX. The GPU rule is checked with the device's platform
replaced (``jax.devices()[0].platform == "gpu"``): MJX-Warp where contacts or constraints can
occur and warp-lang is installed, MJX-JAX for smooth dynamics, for model variants, for samples
split over devices and without warp-lang. JAX's GPU preallocation is flagged for Warp runs and
switched off by the command line before JAX starts.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import warnings

import jax
import pytest

from mjx_mppi import (
    ExecutionConfig,
    HyperparameterError,
    Planner,
    SamplingConfig,
    load_task,
)
from mjx_mppi.tasks import _backend as backends
from mjx_mppi.tasks._model_check import choose_backend

needs_warp = pytest.mark.skipif(
    importlib.util.find_spec("warp") is None, reason="the GPU rule's Warp rows need warp-lang"
)


class _Device:
    platform = "gpu"


@pytest.fixture
def on_a_gpu(monkeypatch):
    """``jax.devices()`` answering a GPU for the choice (nothing is run on it)."""
    real = jax.devices
    monkeypatch.setattr(jax, "devices", lambda *a: [_Device()] if not a else real(*a))


@pytest.mark.parametrize(
    "name", ["double_integrator", "dubins_car", "cartpole_swingup", "arm_reach", "pusher"]
)
def test_on_the_cpu_every_bundled_task_gets_mjx_jax(name):
    backend, reason = choose_backend(load_task(name).mj_model)
    assert (backend, reason) == (
        "jax",
        "on the CPU (MJX-Warp is chosen on a GPU, where it was measured)",
    )


@needs_warp
@pytest.mark.parametrize(
    ("name", "backend", "fragment"),
    [
        ("pusher", "warp", "geoms 'floor' and 'object' can collide: MJX-Warp measured 6-15x"),
        ("arm_reach", "warp", "can collide: MJX-Warp"),
        ("cartpole_swingup", "warp", "joint 'slider' has a range (a limit constraint)"),
        ("dubins_car", "jax", "no contacts or constraints: MJX-JAX measured faster"),
        ("double_integrator", "jax", "no contacts or constraints"),
    ],
)
def test_on_a_gpu_contacts_and_constraints_get_warp(on_a_gpu, name, backend, fragment):
    chosen, reason = choose_backend(load_task(name).mj_model)
    assert chosen == backend
    assert fragment in reason


@needs_warp
def test_on_a_gpu_what_warp_cannot_serve_stays_on_jax(on_a_gpu, monkeypatch):
    model = load_task("pusher").mj_model
    assert choose_backend(model, randomized=True) == (
        "jax",
        "[randomize] plans over model variants, which only MJX-JAX vmaps",
    )
    assert choose_backend(model, shard_samples=True)[0] == "jax"
    from mujoco.mjx import warp as mjx_warp

    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    backend, reason = choose_backend(model)
    assert backend == "jax" and "warp-lang is not installed" in reason


def test_a_planner_resolves_auto_and_says_why():
    task = load_task("double_integrator")
    planner = Planner(task, sampling=SamplingConfig(num_samples=8))
    assert planner.execution.backend == "jax"
    assert planner.backend_reason.startswith("auto: on the CPU")
    asked = Planner(task, sampling=SamplingConfig(num_samples=8), execution=ExecutionConfig("jax"))
    assert asked.backend_reason == "backend = 'jax' was asked for"


def test_graph_mode_where_auto_picks_jax_is_refused_with_the_reason():
    with pytest.raises(
        HyperparameterError, match="backend = 'auto' chose MJX-JAX here \\(on the CPU"
    ):
        Planner(load_task("double_integrator"), execution=ExecutionConfig(graph_mode="warp"))
    with pytest.raises(HyperparameterError, match="applies to backend='warp' only"):
        ExecutionConfig(backend="jax", graph_mode="warp")
    with pytest.raises(HyperparameterError, match="'auto', 'jax', 'warp'"):
        ExecutionConfig(backend="cuda")


def test_warp_under_jax_preallocation_is_flagged(on_a_gpu, monkeypatch):
    monkeypatch.delenv("XLA_PYTHON_CLIENT_PREALLOCATE", raising=False)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_ALLOCATOR", raising=False)
    with pytest.warns(backends.PreallocationWarning, match="XLA_PYTHON_CLIENT_PREALLOCATE=false"):
        backends.check_preallocation()
    monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        backends.check_preallocation()


@needs_warp
def test_the_command_line_turns_preallocation_off_before_jax_starts():
    env = {k: v for k, v in os.environ.items() if k != "XLA_PYTHON_CLIENT_PREALLOCATE"}
    code = (
        "import os, sys; from mjx_mppi.sim import _devices as d; d.leave_room_for_warp(); "
        "print('jax' in sys.modules, os.environ.get('XLA_PYTHON_CLIENT_PREALLOCATE'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["False", "false"]
    kept = subprocess.run(
        [sys.executable, "-c", code],
        env={**env, "XLA_PYTHON_CLIENT_PREALLOCATE": "true"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert kept == ["False", "true"]  # the user's own setting stays


@needs_warp
def test_on_a_gpu_a_contact_cost_term_stays_on_jax(on_a_gpu):
    backend, reason = choose_backend(load_task("pusher").mj_model, contact_terms=True)
    assert (backend, reason) == ("jax", "[[cost.contact]] reads MJX-JAX's contact arrays")
