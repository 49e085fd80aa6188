"""The baselines of the MJX rollout: the hand-written JAX floor and native ``mujoco.rollout``.

Also the inputs every section shares: sample-like controls and the scored rollout
``controls -> (cost, feasible)`` (what the planner reads of a rollout).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_mppi.sim._devices import cpu_cores

FLOOR_PATH = Path(__file__).resolve().parent / "jax_floor.py"
"""The floor module beside this one (``scripts/benchmarks/jax_floor.py``)."""


def load_floor(path: str | Path | None = None):
    """The floor module at ``path`` (default ``FLOOR_PATH``), loaded from its file, or None if
    there is no such file."""
    path = Path(path) if path is not None else FLOOR_PATH
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("jax_floor", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def sample_controls(task, n: int, seed: int = 0):
    """(n, T, nu) sample-like decision controls: zero mean, the task's planner sigma."""
    from .planning import task_settings

    sigma = float(np.mean(task_settings(task).algorithm.sigma))
    return sigma * jax.random.normal(
        jax.random.key(seed), (n, task.horizon, task.nu), jnp.result_type(float)
    )


def scored_rollout(batched, task):
    """jit of ``controls (N, T, nu) -> (cost (N,), feasible (N,))`` from the task's start.

    ``batched(controls, qpos0 (nq,), qvel0 (nv,), params)`` returns a ``mjx_mppi.Rollout`` (the
    MJX rollout) or the pair itself (the floor); ``params`` are the task's defaults.
    """
    dtype = jnp.result_type(float)
    qpos0, qvel0 = jnp.asarray(task.qpos0, dtype), jnp.asarray(task.qvel0, dtype)
    params = {k: jnp.asarray(v, dtype) for k, v in task.params.items()}

    def scored(controls):
        """controls (N, T, nu) -> (cost (N,), feasible (N,))."""
        out = batched(controls, qpos0, qvel0, params)
        return (out.cost, out.feasible) if hasattr(out, "cost") else out

    return jax.jit(scored)


class NativeRollout:
    """``mujoco.rollout`` of the task's MJCF (C MuJoCo, one MjData per thread)."""

    def __init__(self, task, threads: int = 0):
        """Thread pool of ``threads`` MjData (0: one per CPU core) at the task's start state."""
        import mujoco
        from mujoco import rollout

        self.task, self.rollout = task, rollout
        self.model = task.mj_model
        self.threads = threads or cpu_cores()
        self.datas = [mujoco.MjData(self.model) for _ in range(self.threads)]
        data = self.datas[0]
        data.qpos[:], data.qvel[:] = task.qpos0, task.qvel0
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state0 = np.zeros(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, data, self.state0, spec)
        self.qpos_at = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_TIME)

    def full_controls(self, controls: np.ndarray) -> np.ndarray:
        """Decision controls (N, T, nu) -> full ``ctrl`` (N, T, model.nu), float64 numpy
        (``Task.full_controls``: fixed actuators at ``ctrl_fixed``)."""
        return np.asarray(self.task.full_controls(controls), np.float64)

    def states(self, full_controls: np.ndarray) -> np.ndarray:
        """Full-physics states (N, T, state size) after each step of the controls (N, T,
        model.nu)."""
        x0 = np.tile(self.state0, (full_controls.shape[0], 1))
        state, _ = self.rollout.rollout(
            self.model, self.datas, x0, full_controls, persistent_pool=True
        )
        return state

    def score(
        self, states: np.ndarray, controls: np.ndarray, floor
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cost (N,) and feasibility (N,) of the C states (N, T, state size) under the decision
        controls (N, T, nu), with the floor's numpy arithmetic."""
        task, nq, nv = self.task, self.model.nq, self.model.nv
        n, at = states.shape[0], self.qpos_at
        qpos = np.concatenate([np.tile(task.qpos0, (n, 1, 1)), states[..., at : at + nq]], axis=1)
        qvel = np.concatenate(
            [np.tile(task.qvel0, (n, 1, 1)), states[..., at + nq : at + nq + nv]], axis=1
        )
        discs = floor.pillars(task)
        if discs is None:
            clearance = np.full(n, np.inf)
        else:
            clearance = floor.planar_clearance(discs, qpos[:, 1:, :2], xp=np).min(axis=1)
        return floor.evaluate(task, qpos, qvel, controls, clearance, xp=np)

    def close(self):
        """Shut the persistent thread pool down."""
        self.rollout.shutdown_persistent_pool()
