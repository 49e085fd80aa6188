"""The problem: an MJCF scene with a start state, a horizon, a cost and hard constraints.

``mjx_mppi.make_task`` and ``mjx_mppi.load_task`` (exported from ``mjx_mppi``) build a
``Task`` from an MJCF path and keywords, a task file, or a ``TaskDefinition`` (a class with
``model``, ``horizon``, ``cost`` and optionally ``feasible`` and ``params``: the task protocol,
``mjx_mppi.tasks._protocol``); this package adds what a task is made of and checked with: the
bundled models, the
model checks' warnings, what MuJoCo Warp simulates and which backend ``backend = "auto"``
picks, and the model variants of a ``[randomize]`` task.
"""

from mjx_mppi._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "models_dir": "._file",
        "BACKENDS": "._backend",
        "TaskDefinition": "._protocol",
        "ModelWarning": "._model_check",
        "MjxFlagWarning": "._model_check",
        "WARP_SIMULATES": "._model_check",
        "choose_backend": "._model_check",
        "PreallocationWarning": "._backend",
        "variant_models": "._randomize",
        "Randomization": "._randomize",
        "respecify": "._randomize",
        "risk": "._randomize",
    },
)
