"""Memory estimates (mjx_mppi.core._sizes) against XLA's own accounting, and the free-memory reader
(mjx_mppi._memory) against known inputs."""

import jax
import numpy as np
import pytest

from mjx_mppi import HyperparameterError, Planner, Settings, TaskError, load_settings, load_task
from mjx_mppi import _memory as memory
from mjx_mppi.core import _sizes as sizes


@pytest.mark.parametrize("name", ["double_integrator", "dubins_car"])
def test_the_rollout_estimate_bounds_xla_s_memory_of_the_update_within_a_factor_of_two(name):
    """The estimate of N + 1 rollouts against the temporary memory XLA allocates for the
    compiled update at N = 256 (its memory analysis): never below it, at most twice it."""
    task = load_task(name)
    planner = Planner(
        task,
        Settings().replace(num_samples=256, iterations=1, step_size="mppi", shard_samples=False),
    )
    compiled = planner.update.lower(planner.init()).compile()
    actual = compiled.memory_analysis().temp_size_in_bytes
    estimate = 257 * sizes.sample_bytes(task)
    print(
        f"{name}: estimate {estimate} bytes, XLA temp {actual} bytes, ratio {estimate / actual:.2f}"
    )
    assert actual <= estimate <= 2 * actual


def test_the_data_size_read_from_shapes_is_that_of_a_real_mjx_data(di_task):
    from mujoco import mjx

    data = mjx.make_data(di_task.mjx_model)
    assert sizes.data_bytes(di_task) == sum(x.nbytes for x in jax.tree.leaves(data)) > 0


def test_the_host_s_available_memory_is_read_from_meminfo(tmp_path, monkeypatch):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text(
        "MemTotal:       24000000 kB\nMemFree:         1000 kB\nMemAvailable:    1048576 kB\n"
    )
    monkeypatch.setattr(memory, "MEMINFO", str(meminfo))
    assert memory.host_free_bytes() == 2**30
    assert memory.free_bytes() == (2**30, f"available on the host ({meminfo} MemAvailable)")
    monkeypatch.setattr(memory, "MEMINFO", str(tmp_path / "absent"))
    assert memory.host_free_bytes() is None
    memory.require("anything", 1e30, "no fix")  # nothing can be read: nothing refused


def test_a_gpu_s_free_memory_is_its_allocator_s_limit_less_what_is_in_use():
    class Device:
        platform, id = "gpu", 1

        def memory_stats(self):
            return {"bytes_limit": 10 * 2**30, "bytes_in_use": 4 * 2**30}

    assert memory.free_bytes(Device()) == (6 * 2**30, "free on gpu device 1")
    with pytest.raises(
        HyperparameterError,
        match=r"^x needs about 8 GiB \(an estimate\) but 6 GiB is free on gpu device 1; fix it$",
    ):
        memory.require("x", 8 * 2**30, "fix it", Device())
    memory.require("x", 6 * 2**30, "fix it", Device())  # exactly what is free fits


def test_describe_writes_binary_units():
    assert [memory.describe(n) for n in (512, 2048, 32e9, 5.65e12)] == [
        "512 bytes",
        "2 KiB",
        "29.8 GiB",
        "5.14 TiB",
    ]


def test_the_planner_is_refused_exactly_when_its_estimate_exceeds_the_free_memory(
    di_task, monkeypatch
):
    config = Settings().replace(
        num_samples=1000, iterations=1, step_size="mppi", shard_samples=False
    )
    needed = 1001 * sizes.sample_bytes(di_task)
    monkeypatch.setattr(memory, "host_free_bytes", lambda: needed)
    Planner(di_task, config)
    monkeypatch.setattr(memory, "host_free_bytes", lambda: needed - 1)
    with pytest.raises(HyperparameterError, match="num_samples = 1000 rollouts of 10 steps"):
        Planner(di_task, config)


def test_the_lipschitz_estimate_counts_the_hessian_s_host_arrays(di_task, monkeypatch):
    """m = T nu = 10: cost_hessian's two (4, m, m, m) float64 arrays are 64 m^3 = 64000 bytes,
    its 4 m^2 = 400 rollouts 400 samples' worth: refused one byte short of their sum."""
    hessian = 64 * 10**3 + 400 * sizes.sample_bytes(di_task)
    config = load_settings(di_task.source, num_samples=16, shard_samples=False)  # lipschitz
    monkeypatch.setattr(memory, "host_free_bytes", lambda: hessian)
    Planner(di_task, config)
    monkeypatch.setattr(memory, "host_free_bytes", lambda: hessian - 1)
    with pytest.raises(
        HyperparameterError,
        match=r"step_size='lipschitz' \(the cost Hessian by 4 m\^2 = 400 rollouts",
    ):
        Planner(di_task, config)


def test_a_horizon_whose_one_trajectory_cannot_fit_is_a_task_error(monkeypatch):
    monkeypatch.setattr(memory, "host_free_bytes", lambda: 2**20)
    # (T + 1) * (nq + nv + nu) * 8 bytes: 100000 * 3 * 8 = 2.4 MB > 1 MiB; 10000 steps fit.
    load_task("double_integrator", horizon=9999)
    with pytest.raises(
        TaskError,
        match=r"horizon = 99999: one trajectory \(100000 states and 99999 controls\) needs about",
    ):
        load_task("double_integrator", horizon=99999)


def test_an_episode_is_refused_on_the_host_for_c_mujoco_and_on_the_device_for_mjx(monkeypatch):

    task = load_task("dubins_car")
    config = load_settings(task.source, shard_samples=False)
    seen = []
    monkeypatch.setattr(
        memory,
        "require",
        lambda what, needed, fix, device=None, error=None: seen.append((what, needed, device)),
    )
    sizes.check_episode(task, config.sampling, config.execution, 1000, "mujoco")
    sizes.check_episode(task, config.sampling, config.execution, 1000, "mjx")
    (
        (_, loop_c, device_c),
        (episode_c, host_bytes, on_host),
        (episode_mjx, device_bytes, device_mjx),
    ) = seen
    assert on_host is None and device_c is device_mjx is jax.devices()[0]
    assert "max_steps = 1000" in episode_c and episode_c == episode_mjx
    # Per step: nq + nv + nu + 3 + 3 (T + 1) + 11 + 6 causes = 90 numbers, float64 on the host plus
    # the
    # arrays' object overhead, float32 on the device beside the K-loop.
    assert host_bytes == 1000 * (90 * 8 + 15 * 112) and device_bytes == loop_c + 1000 * 90 * 4
    assert np.isclose(
        loop_c,
        1025 * sizes.sample_bytes(task)
        + 2 * sizes.row_bytes(task, config.sampling, config.execution),
    )
