"""Exceptions raised for bad user input, before any compilation."""


class ConfigError(ValueError):
    """Invalid configuration: names the field, the value received, and the fix."""


class TaskError(ConfigError):
    """Invalid MJCF scene or task file."""


class HyperparameterError(ConfigError):
    """Invalid planner hyperparameter."""
