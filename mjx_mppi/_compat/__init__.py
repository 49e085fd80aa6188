"""Names of the 0.1 API that 0.2 replaced, kept for one release; each use warns.

- ``PlannerConfig``: the 25 flat planner options of 0.1, now three values: the algorithm
  (``MPPI``, ``CovarianceAdaptation``, ``CEM``, ``PredictiveSampling``), ``SamplingConfig`` and
  ``ExecutionConfig``. ``Planner(task, PlannerConfig(...))`` still works; ``PlannerConfig.for_task``
  reads the task file's ``[planner]`` table as 0.1 did (``load_settings`` does it now).
- ``AdaptiveGaussianFamily``: now ``mjx_mppi.core.DiagonalGaussianFamily``.
- The flat modules the 0.1 README named (``mjx_mppi.record``, ``mjx_mppi.record_read``,
  ``mjx_mppi.randomize``, ``mjx_mppi.model_check``, ``mjx_mppi.families``): the modules beside
  this file, found through ``mjx_mppi.__path__``; each name read from them warns and is the
  one of its new home.
"""

from __future__ import annotations

import dataclasses
import importlib
import warnings
from pathlib import Path
from typing import Any

RELEASE = "0.2"


def deprecated(old: str, new: str, stacklevel: int = 3) -> None:
    """One ``DeprecationWarning``: ``old`` is ``new`` now and goes after one release."""
    warnings.warn(
        f"{old} is deprecated since mjx_mppi {RELEASE} and will be removed in the next release; "
        f"use {new}",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def module_alias(old: str, names: dict[str, str]):
    """The ``__getattr__`` of an old module ``old``: each of ``names`` (name -> its new home,
    ``"package.module:attribute"``) warns once per use and returns the new object."""

    def __getattr__(name: str):
        if name not in names:
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        module, _, attribute = names[name].partition(":")
        public = names[name].split(":")[0].split("._")[0]
        deprecated(f"{old}.{name}", f"{public}.{attribute}")
        return getattr(importlib.import_module(module), attribute)

    return __getattr__


# 0.1's top-level names that moved to a subpackage: name -> (new package, new name).
MOVED = {
    "AdaptiveGaussianFamily": ("mjx_mppi.core", "DiagonalGaussianFamily"),
    "GaussianFamily": ("mjx_mppi.core", "GaussianFamily"),
    "LogNormalMixtureFamily": ("mjx_mppi.core", "LogNormalMixtureFamily"),
    "STATUS_NAMES": ("mjx_mppi.core", "STATUS_NAMES"),
    "STEP_SIZE_POLICIES": ("mjx_mppi.core", "STEP_SIZE_POLICIES"),
    "ALGORITHMS": ("mjx_mppi.core", "algorithm_names"),
    "Rollout": ("mjx_mppi.sim", "Rollout"),
    "make_rollout": ("mjx_mppi.sim", "make_rollout"),
    "models_dir": ("mjx_mppi.tasks", "models_dir"),
    "MjxFlagWarning": ("mjx_mppi.tasks", "MjxFlagWarning"),
    "ModelWarning": ("mjx_mppi.tasks", "ModelWarning"),
}


def moved(name: str):
    """The object 0.1 exported as ``mjx_mppi.<name>``, with a warning naming its new home."""
    package, new = MOVED[name]
    deprecated(
        f"mjx_mppi.{name}",
        f"{package}.{new}" + ("()" if name == "ALGORITHMS" else ""),
        stacklevel=4,
    )
    value = getattr(importlib.import_module(package), new)
    return value() if name == "ALGORITHMS" else value


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """0.1's flat planner options (deprecated): construction warns and validates them as the
    three configs they now are (``planner_configs``); a ``Planner`` takes it in the algorithm's
    place. Fields and defaults as in 0.1."""

    num_samples: int = 1024
    iterations: int = 10
    temperature: float = 1.0
    sigma: Any = 1.0
    step_size: str = "mppi"
    eta: float = 1.0
    tolerance: float = 0.0
    antithetic: bool = True
    seed: int = 0
    adaptive_min_step: float = 0.1
    adaptive_max_step: float = 20.0
    logged_samples: int = 0
    curvature_diagnostic: bool = False
    plan_choice: str = "mean"
    shard_samples: bool = False
    backend: str = "jax"
    graph_mode: str | None = None
    family: str = "gaussian"
    algorithm: str = "mppi"
    elite_fraction: float = 0.1
    smoothing: float = 0.9
    sigma_min: Any = None
    sigma_max: Any = None
    knots: int | None = None
    spline: str = "zero"

    def __post_init__(self):
        """Warn, then validate (``HyperparameterError`` as the new configs raise it)."""
        deprecated(
            "mjx_mppi.PlannerConfig",
            "MPPI(...) (or another algorithm), SamplingConfig(...) and "
            "ExecutionConfig(...), or load_settings(task_file)",
            stacklevel=4,
        )
        self.planner_configs()

    def planner_configs(self):
        """``(algorithm, SamplingConfig, ExecutionConfig)`` of these options: the options the
        chosen algorithm lacks count only where they differ from 0.1's defaults."""
        from mjx_mppi.core.algorithms._registry import planner_configs

        defaults = {f.name: f.default for f in dataclasses.fields(PlannerConfig)}
        values = dataclasses.asdict(self)
        from mjx_mppi.core.algorithms._registry import algorithm_class

        own = set(algorithm_class(self.algorithm).option_names())
        others = {
            n
            for n in (
                "family",
                "elite_fraction",
                "smoothing",
                "sigma_min",
                "sigma_max",
                "step_size",
                "eta",
                "adaptive_min_step",
                "adaptive_max_step",
            )
            if n not in own
        }
        return planner_configs(
            {k: v for k, v in values.items() if k not in others or v != defaults[k]}
        )

    @classmethod
    def for_task(cls, task, **overrides) -> PlannerConfig:
        """The task file's ``[planner]`` table (where the task came from a file) with keyword
        overrides (None keeps), as 0.1 read it from the task."""
        deprecated("PlannerConfig.for_task", "load_settings(task_file, **options)")
        values: dict[str, Any] = {}
        source = Path(task.source)
        if source.suffix == ".toml" and source.is_file():
            from mjx_mppi._settings import load_settings

            values = load_settings(source).planner_options()
        fields = {f.name for f in dataclasses.fields(cls)}
        for key in overrides:
            if key not in fields:
                from mjx_mppi._errors import HyperparameterError

                raise HyperparameterError(
                    f"unknown planner option {key!r}; options are {sorted(fields)}"
                )
        values.update({k: v for k, v in overrides.items() if v is not None})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return cls(**{k: v for k, v in values.items() if k in fields})
