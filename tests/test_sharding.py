"""Samples sharded across devices with JAX's own sharding give the single-device plan.

Runs in a subprocess with 4 virtual CPU devices (XLA_FLAGS must be set before JAX starts),
so the rest of the suite keeps one device.
"""

import json
import sys
import textwrap

import pytest

from conftest import FAST_COMPILE_XLA_FLAGS

SCRIPT = textwrap.dedent(
    """
    import json, jax, numpy as np
    from mjx_mppi import Planner, Settings, load_settings
    from mjx_mppi import load_task

    assert jax.device_count() == 4, jax.devices()
    out = {}
    # One task: the sharding (Planner._rollout_samples) does not depend on the task's dynamics,
    # and the double integrator compiles in a fraction of the Dubins car's time.
    for name, overrides in (("double_integrator", dict(sigma=0.3)),):
        task = load_task(name)
        plans = {}
        for shard in (False, True):
            config = load_settings(task.source, num_samples=64, iterations=5, seed=3,
                                   shard_samples=shard, **overrides)
            planner = Planner(task, config)
            state, info = planner.optimize(planner.init())
            plans[shard] = dict(theta=np.asarray(state.theta).tolist(),
                                free_energy=np.asarray(info.free_energy).tolist(),
                                acceptance=np.asarray(info.acceptance).tolist(),
                                sharding=str(planner.sample_sharding))
        out[name] = plans
    # A moved goal compiles nothing: the replaced parameter keeps the state's sharding (the
    # sharded planner's optimize is compiled above, for a state straight from init).
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: compiles.append(event) if "backend_compile" in event else 0)
    state = planner.with_params(planner.init(), {"qpos_target": np.array([0.5])})
    for moved in (False, True, False):
        if moved:
            state = planner.with_params(state, {"qpos_target": np.array([-0.5])})
        state, _ = planner.optimize(state)
    out["moved_goal_compiles"] = len(compiles)
    print(json.dumps(out))
    """
)


FOUR_DEVICES = dict(
    XLA_FLAGS=f"{FAST_COMPILE_XLA_FLAGS} --xla_force_host_platform_device_count=4",
    JAX_PLATFORMS="cpu",
)


def _sharded_and_single_device_plans(out, run):
    return run([sys.executable, "-c", SCRIPT], env_changes=FOUR_DEVICES, text=True, timeout=600)


@pytest.mark.e2e
@pytest.mark.job.with_args(_sharded_and_single_device_plans)
def test_sharded_plan_equals_single_device_plan_on_four_virtual_devices(job):
    result, _ = job
    assert result.returncode == 0, result.stderr[-3000:]
    import numpy as np

    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out.pop("moved_goal_compiles") == 0, "a moved goal recompiled the sharded planner"
    for name, plans in out.items():
        single, sharded = plans["false"], plans["true"]
        assert "NamedSharding" in sharded["sharding"] and single["sharding"] == "None"
        np.testing.assert_allclose(
            sharded["theta"], single["theta"], rtol=1e-5, atol=1e-5, err_msg=name
        )
        np.testing.assert_allclose(
            sharded["free_energy"], single["free_energy"], rtol=1e-5, err_msg=name
        )
        np.testing.assert_array_equal(sharded["acceptance"], single["acceptance"], err_msg=name)


def _ten_samples_on_four_devices(out, run):
    code = textwrap.dedent(
        """
        from mjx_mppi import HyperparameterError
        from mjx_mppi import Planner, Settings, load_settings
        from mjx_mppi import load_task
        try:
            settings = Settings().replace(num_samples=10, shard_samples=True)
            Planner(load_task("double_integrator"), settings)
        except HyperparameterError as e:
            print("REJECTED", e)
        """
    )
    return run([sys.executable, "-c", code], env_changes=FOUR_DEVICES, text=True, timeout=300)


@pytest.mark.e2e
@pytest.mark.job.with_args(_ten_samples_on_four_devices)
def test_sample_count_must_divide_across_devices(job):
    result, _ = job
    assert "REJECTED num_samples (10) must be a multiple of the 4 devices" in result.stdout, (
        result.stderr[-2000:]
    )
