"""Validators for user input, shared by every config and task field.

Each checks one value where it enters the library and raises the given ``ConfigError``
subclass with a message naming the field, the value received and what was expected, so the
fix is in the message (diffrax/equinox style). Nothing here imports JAX.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mjx_mppi._errors import ConfigError, HyperparameterError, TaskError


def is_number(value: Any) -> bool:
    """A real number that is not a bool (``True`` is an int in Python, never a number here)."""
    return not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))


# The largest count (samples, iterations, steps, logged samples, horizon) a planner takes: its
# counters and array indices are int32 inside the compiled programs.
INT32_MAX = 2**31 - 1


def integer(
    name: str,
    value: Any,
    minimum: int,
    error: type[ConfigError] = HyperparameterError,
    *,
    maximum: int = INT32_MAX,
    why: str = "the planner counts in int32",
) -> int:
    """``value`` as an int in ``[minimum, maximum]`` (``why`` says where the maximum comes from);
    bools, floats and strings are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise error(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value > maximum:
        raise error(
            f"{name} = {value} is too large: at most {maximum} ({why}); use a smaller value"
        )
    return int(value)


def representable(
    name: str,
    value: Any,
    dtype: Any,
    error: type[ConfigError] = HyperparameterError,
    *,
    power: int = 1,
    zero: bool = False,
) -> None:
    """Refuse a finite ``value`` whose ``power``-th power (the planner's use: sigma enters as the
    variance sigma^2 and its inverse) over- or underflows in ``dtype`` (a numpy float dtype, the
    one the planner computes in): it must lie in ``[tiny^(1/power), max^(1/power)]`` (its normal
    range), or be 0 where ``zero`` allows it."""
    info = np.finfo(dtype)
    low, high = float(info.tiny) ** (1 / power), float(info.max) ** (1 / power)
    magnitude = abs(float(value))
    if (zero and magnitude == 0) or low <= magnitude <= high:
        return
    fault = "overflows to inf" if magnitude > high else "underflows to 0"
    head = (
        f"{name} = {float(value):g} {fault}"
        if power == 1
        else f"{name} = {float(value):g}: {name}^{power} {fault}"
    )
    raise error(
        f"{head} in {info.dtype}, the dtype the planner computes in; use a value "
        f"in [{low:.3g}, {high:.3g}]"
        + (" (or 0)" if zero else "")
        + (" or turn on float64 (jax_enable_x64)" if info.dtype == np.float32 else "")
    )


def finite(
    name: str,
    value: Any,
    *,
    positive: bool = False,
    allow_zero: bool = False,
    error: type[ConfigError] = HyperparameterError,
) -> float:
    """``value`` as a finite float; with ``positive``, ``> 0`` (``>= 0`` with ``allow_zero``)."""
    ok = is_number(value) and math.isfinite(value)
    if ok and positive:
        ok = value > 0 or (allow_zero and value == 0)
    if not ok:
        bound = (" >= 0" if allow_zero else " > 0") if positive else ""
        raise error(f"{name} must be a finite number{bound}, got {value!r}")
    return float(value)


def flag(name: str, value: Any, error: type[ConfigError] = HyperparameterError) -> bool:
    """``value`` as a bool; 0/1 and strings are refused."""
    if not isinstance(value, bool):
        raise error(f"{name} must be true or false, got {value!r}")
    return value


def one_of(
    name: str, value: Any, options: Sequence[str], error: type[ConfigError] = HyperparameterError
) -> str:
    """``value`` if it is one of ``options``."""
    if not isinstance(value, str) or value not in options:
        raise error(f"{name} must be one of {list(options)}, got {value!r}")
    return value


def real_array(value: Any) -> np.ndarray | None:
    """``value`` as a float64 array if every element is a real number, else None.

    Strings and booleans are refused even inside lists (``np.asarray(["2.5"], float)`` would
    read the string as a number, and ``[True, 1]`` as integers); ragged nesting is refused.
    """
    if isinstance(value, (str, bytes, bool)):
        return None
    try:
        elements = np.asarray(value, dtype=object)
    except (TypeError, ValueError):
        return None
    if not all(is_number(v) for v in elements.reshape(-1)):
        return None
    return elements.astype(np.float64)


def vector(
    name: str, value: Any, length: int, error: type[ConfigError] = HyperparameterError
) -> np.ndarray:
    """``value`` as a finite float64 vector of shape (length,)."""
    array = real_array(value)
    if array is None or array.shape != (length,) or not np.isfinite(array).all():
        shape = "not numeric" if array is None else f"shape {array.shape}"
        raise error(
            f"{name} must be a finite vector of {length} numbers, got {shape}; pass one value per "
            "coordinate"
        )
    return array


def control_sequence(
    name: str,
    value: Any,
    horizon: int,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    reject: bool,
    error: type[ConfigError] = HyperparameterError,
) -> np.ndarray:
    """A nominal control sequence as a finite (horizon, nu) float64 array: ``value`` is (nu,)
    (held over the horizon) or (horizon, nu). ``lower``/``upper`` (nu,) are the control box;
    under ``reject`` every entry must lie in it (a mean outside makes the samples around it
    infeasible), and None gives zeros moved into the box."""
    nu = len(lower)
    if value is None:
        return np.broadcast_to(np.clip(0.0, lower, upper), (horizon, nu)).copy()
    array = real_array(value)
    if array is not None and array.shape == (nu,):
        array = np.broadcast_to(array, (horizon, nu)).copy()
    if array is None or array.shape != (horizon, nu) or not np.isfinite(array).all():
        got = (
            "not numeric"
            if array is None
            else f"shape {array.shape}"
            if array.shape != (horizon, nu)
            else "non-finite values"
        )
        raise error(
            f"{name} must be {nu} finite number{'s' * (nu != 1)} (one per decision actuator, held "
            "over the horizon) or a "
            f"({horizon}, {nu}) array (one row per step of the horizon {horizon}), got {got}"
        )
    outside = np.argwhere((array < lower) | (array > upper))
    if reject and outside.size:
        t, j = (int(i) for i in outside[0])
        raise error(
            f"{name}[{t}][{j}] = {array[t, j]:g} lies outside the control box [{lower[j]:g}, "
            f"{upper[j]:g}] of "
            f"decision actuator {j}, so the samples around it are infeasible under controls = "
            '"reject"; '
            'move it inside the ctrlrange or use controls = "clip"'
        )
    return array


def accepts(fn: Any, count: int) -> bool:
    """``fn`` can be called with ``count`` positional arguments (False where no signature can
    be read, e.g. some builtins)."""
    try:
        inspect.signature(fn).bind(*([None] * count))
    except (TypeError, ValueError):
        return False
    return True


def known_keys(table, allowed, where: str, label: str | None = None) -> None:
    """``TaskError`` for the first key of ``table`` not in ``allowed``: ``"{where}: unknown key
    'k' in {label}; allowed keys are [...]"`` (without `` in {label}`` when label is None)."""
    for key in table:
        if key not in allowed:
            inside = f" in {label}" if label is not None else ""
            raise TaskError(
                f"{where}: unknown key {key!r}{inside}; allowed keys are {sorted(allowed)}"
            )
