"""What one benchmark run measures (``BenchConfig``) and the benchmark's constants."""

from __future__ import annotations

import dataclasses

PAPER_RUNTIME_S = {
    "MPPI (K=1)": 16.8,
    "Log-MPPI": 17.1,
    "M-MPPI (K=5)": 34.4,
    "M-MPPI (K=10)": 47.8,
}
"""The paper's Table 1 runtimes, seconds per closed-loop run (its hardware)."""

SECTIONS = ("rollouts", "planner", "mpc", "scaling", "levers", "solver", "profile", "cache")
"""Every section, in the order a run measures them (``xla_flags`` rides on ``levers``)."""

GPU_SIZES = (256, 1024, 4096, 16384, 65536, 131072)
CPU_SIZES = (256, 1024, 4096)
XLA_FLAG_VARIANTS = {
    "command buffers off": ("--xla_gpu_enable_command_buffer=", "baseline"),
    "command buffers + WHILE/CONDITIONAL": (
        "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL",
        "baseline",
    ),
    "command buffers + WHILE/CONDITIONAL + loop unroll": (
        "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL "
        "--xla_gpu_command_buffer_unroll_loops=true",
        "baseline",
    ),
    "one host device per core": (
        "--xla_force_host_platform_device_count={cores}",
        "baseline,shard_batch",
    ),
}
"""Flag sets tried against the default by ``levers`` (flags, levers run under them): the GPU's
command buffers (CUDA graphs), and on the CPU one XLA device per core so the batch can be
split across cores (XLA's CPU backend runs a vmapped rollout on few threads)."""
GPU_FLAG_VARIANTS = tuple(k for k in XLA_FLAG_VARIANTS if "command buffers" in k)
CPU_FLAG_VARIANTS = ("one host device per core",)

DEFAULT_LEVERS = ("baseline", "mjx_options", "donate_state")
"""The levers a full run measures (``levers.LEVERS`` has them all, ``shard_batch`` included)."""


@dataclasses.dataclass
class BenchConfig:
    """What one benchmark run measures. Defaults depend on the backend (see ``for_backend``)."""

    sections: tuple[str, ...] = SECTIONS
    tasks: tuple[str, ...] = ("dubins_car", "double_integrator")
    sizes: tuple[int, ...] = CPU_SIZES
    planner_sizes: tuple[int, ...] = (1024, 16384)
    iterations: int = 10
    mpc_methods: tuple[str, ...] = tuple(PAPER_RUNTIME_S)
    mpc_plants: tuple[str, ...] = ("mujoco", "mjx")
    mpc_seeds: tuple[int, ...] = (0, 1, 2)
    scaling_horizons: tuple[int, ...] = (5, 10, 20, 40)
    scaling_sizes: tuple[int, ...] = (1024,)
    lever_rollout_size: int = 4096
    profile_sizes: tuple[int, ...] = (1024, 4096)
    levers: tuple[str, ...] = DEFAULT_LEVERS
    xla_flag_variants: tuple[str, ...] = CPU_FLAG_VARIANTS
    min_repeats: int = 5
    min_total_s: float = 0.3
    max_repeats: int = 200
    max_call_s: float = 3.0
    native_threads: int = 0  # 0: all CPU cores of this process
    solver_scenes: tuple[str, ...] = ("cartpole_swingup", "arm_reach", "pusher")
    solver_size: int = 256  # N of the solver section (the bundled contact scenes' own)
    solver_rounds: int = 7
    solver_c_samples: int = 16

    @classmethod
    def for_backend(cls, backend: str, quick: bool = False) -> BenchConfig:
        """The defaults for ``backend`` ("cpu" or "gpu"); ``quick``: tiny sizes (smoke test)."""
        if quick:
            return cls(
                sections=("rollouts", "planner", "mpc", "scaling", "levers", "solver", "profile"),
                sizes=(64,),
                planner_sizes=(64,),
                iterations=2,
                mpc_methods=("MPPI (K=1)",),
                mpc_plants=("mujoco",),
                mpc_seeds=(0,),
                scaling_horizons=(5,),
                scaling_sizes=(64,),
                lever_rollout_size=64,
                profile_sizes=(64,),
                levers=("baseline", "mjx_options"),
                solver_size=16,
                solver_rounds=2,
                solver_c_samples=2,
                xla_flag_variants=(),
                min_repeats=2,
                min_total_s=0.0,
                max_repeats=2,
            )
        if backend == "gpu":
            return cls(
                sections=("rollouts", "planner", "mpc", "scaling", "levers", "solver", "profile"),
                sizes=GPU_SIZES,
                scaling_horizons=(5, 10, 20, 40, 80),
                scaling_sizes=(1024, 16384),
                lever_rollout_size=131072,
                profile_sizes=(1024, 131072),
                xla_flag_variants=GPU_FLAG_VARIANTS,
                max_call_s=2.0,
                solver_rounds=20,
            )
        # Two CPU cores: compilation dominates, so slow calls get fewer repeats.
        return cls(min_repeats=3, mpc_seeds=(0, 1))
