"""The closed loop: plan, apply the first control to a C MuJoCo or MJX plant, warm-start.

Its names (``run_mpc``, ``MpcConfig``, ``MpcResult``) are exported from ``mjx_mppi``.
"""
