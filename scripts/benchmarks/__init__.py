"""The benchmark harness of ``python scripts/bench.py`` (kept out of the ``mjx_mppi`` package).

Rollout throughput, planner latency and closed-loop MPC time on the default JAX device, with
two baselines: the hand-written JAX floor (``jax_floor``) and native ``mujoco.rollout``.
Modules:

- ``config``: ``BenchConfig`` (what one run measures) and the constants (sizes, XLA_FLAGS
  variants, the paper's runtimes).
- ``timing``: median-of-repeats timing, compile timing, kernel and byte counts.
- ``machine``: ``machine_info()``, the date/device/versions record every JSON result carries
  (also used by the reproduction scripts).
- ``baselines``: the floor loader, sample-like controls, the scored rollout and native
  ``mujoco.rollout``.
- ``rollouts``, ``planning``, ``closed_loop``, ``stages``, ``levers``, ``children``: the sections.
- ``targets``, ``tables``, ``figure``: the targets, the markdown tables and the scaling plot.
- ``cli``: ``run(config)`` and ``main(argv)``, the command line of ``scripts/bench.py``.

The folder is named ``benchmarks`` (not ``bench``) so that it does not shadow the entry script
``scripts/bench.py`` as a module name. Only the public ``mjx_mppi`` API is used; nothing here
patches JAX or the library. Importing the package imports neither matplotlib nor Rerun.
"""
