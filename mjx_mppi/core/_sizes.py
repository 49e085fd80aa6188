"""The memory a planner's and an episode's arrays take, estimated from N, T and the model.

Checked (``mjx_mppi._memory.require``) when a planner is built or a run starts, before anything
is compiled, so a run too large for the device is one line naming the estimate, the free
memory and the option to lower, not an out-of-memory traceback from inside XLA. The estimates
count the arrays that dominate:

- one rollout sample (in each of the R model variants of a ``[randomize]`` task): the ``mjx.Data``
it carries through the scan (its fields' bytes, read
  with ``jax.eval_shape``: nothing is allocated or compiled), the T+1 states kept for the cost
  (qpos, qvel, the applied controls, the body position and obstacle distance, the traced
  sites, bodies and sensors) and two copies of its T nu controls. Against XLA's memory
  analysis of the compiled update (CPU), per sample from N = 256 to 2048: 1.45 times its
  temporary memory for the double integrator at T = 10, 1.51 at T = 100, 1.53 for Dubins;
  tests/test_sizes.py checks the whole estimate lies between 1 and 2 times it at N = 256. An
  upper bound, then, that does not refuse runs which fit;
- the planner: N + 1 samples (the mean rides along), and the K-loop's diagnostics, one
  ``IterationInfo`` row per iteration (the mean, and the logged samples' paths), twice (the
  loop's carry in and out);
- ``step_size="lipschitz"``: ``step_size.cost_hessian`` forms two (4, m, m, m) float64 host
  arrays (the offsets and the batch) and rolls out 4 m^2 sequences, m = T nu;
- an MPC episode: every step's states, control and plan path, kept for the result.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_mppi import _memory as memory
from mjx_mppi.core._config import ExecutionConfig, SamplingConfig
from mjx_mppi.sim._rollout import VIOLATION_NAMES
from mjx_mppi.tasks._task import Task

# Per MPC step on the host: a dozen numpy arrays (~112 bytes of object each) besides their data.
_HOST_ROW_OVERHEAD = 15 * 112
_SCALARS_PER_ITERATION = 10 + len(
    VIOLATION_NAMES
)  # IterationInfo's scalars and the per-cause counts


def _itemsize() -> int:
    """Bytes of the float the planner computes in (float32 unless jax_enable_x64)."""
    import jax.numpy as jnp

    return np.dtype(jnp.result_type(float)).itemsize


def data_bytes(task: Task) -> int:
    """Bytes of one ``mjx.Data`` of the task's model (from its shapes alone)."""
    import jax

    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    shapes = jax.eval_shape(lambda: mjx.make_data(task.mj_model))
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(shapes)))


def _traced(task: Task) -> tuple[int, int]:
    """(floats per state of the traced sites, bodies and sensors, P traced positions)."""
    model, trace = task.mj_model, task.trace
    sensors = sum(
        int(model.sensor_dim[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, n)])
        for n in trace.sensors
    )
    # A site: position, orientation matrix and its path; a body: position, quaternion and path.
    return 15 * len(trace.sites) + 10 * len(trace.bodies) + sensors, len(trace.sites) + len(
        trace.bodies
    )


def sample_bytes(task: Task) -> int:
    """The estimate of one rollout sample (module docstring); a task with ``[randomize]`` rolls
    each sample out in each of its R model variants."""
    model = task.mj_model
    floats_per_state = model.nq + model.nv + task.nu + 3 + 1 + _traced(task)[0]
    variants = task.randomization.variants if task.randomization is not None else 1
    return variants * (
        data_bytes(task)
        + ((task.horizon + 1) * floats_per_state + 2 * task.num_decisions) * _itemsize()
    )


def row_bytes(task: Task, sampling: SamplingConfig, execution: ExecutionConfig) -> int:
    """One row of the K-loop's diagnostics (``IterationInfo``), with the logged samples' paths."""
    states, logged, paths = task.horizon + 1, execution.logged_samples, 1 + _traced(task)[1]
    floats = _SCALARS_PER_ITERATION + task.num_decisions
    if logged:
        floats += (
            logged * states * 3 * paths + 2 * logged + sampling.num_samples + states * 3 * paths
        )
    return floats * _itemsize()


def _devices(execution: ExecutionConfig) -> tuple[object, int]:
    """(the first device the samples run on, how many ways the samples are split in its memory:
    XLA's CPU devices share the host's)."""
    import jax

    devices = jax.devices() if execution.shard_samples else jax.devices()[:1]
    return devices[0], 1 if devices[0].platform == "cpu" else len(devices)


def _rollouts_bytes(task: Task, sampling: SamplingConfig, execution: ExecutionConfig) -> int:
    """N + 1 rollout samples, on one device."""
    _, split = _devices(execution)
    return (-(-sampling.num_samples // split) + 1) * sample_bytes(task)


def check_planner(
    task: Task, sampling: SamplingConfig, execution: ExecutionConfig, *, hessian: bool
) -> None:
    """The planner's rollouts and, with ``hessian`` (the ``lipschitz`` policy), the cost
    Hessian's (``HyperparameterError``)."""
    device, _ = _devices(execution)
    memory.require(
        f"num_samples = {sampling.num_samples} rollouts of {task.horizon} steps",
        _rollouts_bytes(task, sampling, execution),
        "lower num_samples or the horizon",
        device,
    )
    if hessian:
        m = task.num_decisions
        what = (
            f"step_size='lipschitz' (the cost Hessian by 4 m^2 = {4 * m * m} rollouts of the m = T "
            f"nu = {m} "
            "decisions)"
        )
        fix = "use step_size 'adaptive', 'fixed' or 'mppi', or a shorter horizon"
        host, device_part = 64 * m**3, 4 * m * m * sample_bytes(task)
        if device.platform == "cpu":
            memory.require(what, host + device_part, fix)
        else:
            memory.require(what, host, fix)
            memory.require(what, device_part, fix, device)


def _loop_bytes(task: Task, sampling: SamplingConfig, execution: ExecutionConfig, rows: int) -> int:
    """The rollouts and ``rows`` rows of diagnostics (carried in and out of the loop)."""
    return _rollouts_bytes(task, sampling, execution) + 2 * rows * row_bytes(
        task, sampling, execution
    )


def check_iterations(
    task: Task, sampling: SamplingConfig, execution: ExecutionConfig, rows: int
) -> None:
    """``rows`` iterations of the K-loop in one compiled program (``HyperparameterError``)."""
    fix = "lower iterations" + (" or the logged samples" if execution.logged_samples else "")
    memory.require(
        f"{rows} iterations in one program (iterations = {sampling.iterations}, N = "
        f"{sampling.num_samples})",
        _loop_bytes(task, sampling, execution, rows),
        fix,
        _devices(execution)[0],
    )


def check_episode(
    task: Task, sampling: SamplingConfig, execution: ExecutionConfig, max_steps: int, plant: str
) -> None:
    """An MPC episode of ``max_steps`` steps: its K-loop and its per-step columns, on the
    device for the MJX ``plant`` (buffers allocated up front), on the host for C MuJoCo."""
    model = task.mj_model
    floats = model.nq + model.nv + task.nu + 3 + 3 * (task.horizon + 1) + 11 + len(VIOLATION_NAMES)
    what = (
        f"an episode of max_steps = {max_steps} MPC steps (each keeps its state, control and "
        "plan path)"
    )
    if plant == "mjx":
        needed = (
            _loop_bytes(task, sampling, execution, sampling.iterations)
            + max_steps * floats * _itemsize()
        )
        memory.require(what, needed, "lower max_steps or iterations", _devices(execution)[0])
    else:
        check_iterations(task, sampling, execution, sampling.iterations)
        memory.require(what, max_steps * (floats * 8 + _HOST_ROW_OVERHEAD), "lower max_steps")
