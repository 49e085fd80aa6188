"""Exceptions raised for bad user input, before any compilation."""


class ConfigError(ValueError):
    """Invalid configuration: names the field, the value received, and the fix."""


class TaskError(ConfigError):
    """Invalid MJCF scene or task file."""


class HyperparameterError(ConfigError):
    """Invalid planner hyperparameter."""


class MissingExtraError(ConfigError, ImportError):
    """An optional dependency (an extra of the package) is not installed."""


def require_extra(module: str, extra: str, purpose: str):
    """Import ``module`` (an optional dependency) or raise ``MissingExtraError`` naming what
    needs it and the install command of the ``extra`` that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module.split(".")[0]:
            raise
        raise MissingExtraError(
            f"{purpose} needs {module.split('.')[0]}, which is not installed: "
            f"pip install 'mjx-mppi[{extra}]'"
        ) from None


def has_module(module: str) -> bool:
    """Whether ``module`` can be imported (looked up, not imported)."""
    import importlib.util

    return importlib.util.find_spec(module) is not None
