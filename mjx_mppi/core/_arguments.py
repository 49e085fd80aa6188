"""Host checks of the arguments of the planner's public calls, before anything is traced.

Every public method of ``Planner`` that runs a compiled program checks what it is given first
and raises ``HyperparameterError`` (one line: the argument, what was expected, what was given)
instead of an exception from inside MJX or a silent recompilation for a state of another shape:

- a ``PlannerState`` must be one (not a dict, None or a tuple) and match, leaf by leaf (shape
  and dtype), the state this planner's ``init`` makes: a state of another task (another nq,
  horizon or number of actuators), another number of knots or another family is refused;
- a plant state ``qpos``/``qvel`` must be a real vector of exactly (nq,) / (nv,) and finite;
- counts are integers in their range.

Values inside a trace (``jax.vmap(planner.update)``, the MJX plant's episode) are checked for
shape and dtype only: their values are not known yet.
"""

from __future__ import annotations

import inspect
from typing import Any

import jax
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import HyperparameterError
from mjx_mppi.core._types import IterationInfo, PlannerState, StepInfo


class Checked:
    """A jitted function behind a host check of its arguments.

    A call binds the arguments to ``pure``'s signature (a wrong count is Python's own
    ``TypeError``), passes each named in ``checks`` through its check (which raises or returns
    the value to pass on: lists become arrays) and calls the jitted function in the same form
    (positional stays positional, so its cache is not split). Every other attribute (``lower``,
    ``trace``, ``eval_shape``, ...) is the jitted function's, unchecked.
    """

    def __init__(self, pure, jitted, checks: dict):
        self._jitted, self._checks = jitted, checks
        self._signature = inspect.signature(pure)
        self.__name__ = pure.__name__.lstrip("_")
        self.__doc__ = pure.__doc__
        self.__wrapped__ = jitted

    def __call__(self, *args, **kwargs):
        bound = self._signature.bind(*args, **kwargs)
        for name, check in self._checks.items():
            if name in bound.arguments:
                bound.arguments[name] = check(bound.arguments[name])
        return self._jitted(*bound.args, **bound.kwargs)

    def __getattr__(self, name: str):
        return getattr(self._jitted, name)

    def __repr__(self) -> str:
        return f"<checked jitted {self.__name__}>"


def traced(value: Any) -> bool:
    """Whether ``value`` is a JAX tracer (inside ``jit``/``vmap``: its values are unknown)."""
    return isinstance(value, jax.core.Tracer)


def describe(value: Any) -> str:
    """A short description of what was given: its type, and its shape and dtype for arrays."""
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        return f"{type(value).__name__} of shape {tuple(value.shape)} {value.dtype}"
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value).__name__
    if isinstance(value, (list, tuple)):
        return f"a {type(value).__name__} of length {len(value)}"
    return type(value).__name__ if value is not None else "None"


def _leaf(value) -> tuple[tuple, str]:
    shape = tuple(np.shape(value))
    dtype = getattr(value, "dtype", None)
    return shape, str(dtype if dtype is not None else np.asarray(value).dtype)


def signature(tree) -> tuple:
    """(tree structure, the leaves' shapes and dtypes): what a state of one planner shares."""
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((getattr(x, "shape", None), getattr(x, "dtype", None)) for x in leaves)


def state(
    template: PlannerState,
    value: Any,
    task_name: str,
    name: str = "state",
    *,
    expected: tuple | None = None,
    check_start: bool = True,
) -> None:
    """``HyperparameterError`` unless ``value`` is a ``PlannerState`` with ``template``'s tree
    structure and leaf shapes and dtypes (``template``: ``jax.eval_shape`` of this planner's
    init; ``expected``: its `signature`, the fast path), with a finite start state where its
    values are known (unless ``check_start`` is False: a call that replaces it)."""
    if not isinstance(value, PlannerState):
        raise HyperparameterError(
            f"{name} must be a PlannerState (from this planner's init() or a previous step), "
            f"got {describe(value)}"
        )
    if expected is None or signature(value) != expected:
        _mismatch(template, value, task_name, name)
    if not check_start:
        return
    for field in ("qpos0", "qvel0"):
        start = getattr(value, field)
        if not traced(start) and not np.isfinite(np.asarray(start)).all():
            raise HyperparameterError(
                f"{name}.{field} is not finite ({np.asarray(start).tolist()}): the rollouts "
                "would start from it; set a finite start (init(qpos0=..., qvel0=...))"
            )


def _mismatch(template: PlannerState, value: PlannerState, task_name: str, name: str) -> None:
    """The field-by-field comparison behind `state`: raises naming the first field that differs
    (a leaf's shape or dtype may also differ only in how it is stored: then nothing is raised)."""
    fix = "the state belongs to another task or planner; make one with this planner's init()"
    for field in PlannerState._fields:
        got, want = getattr(value, field), getattr(template, field)
        got_leaves, got_tree = jax.tree_util.tree_flatten_with_path(got)
        want_leaves, want_tree = jax.tree_util.tree_flatten(want)
        if got_tree != want_tree:
            raise HyperparameterError(
                f"{name}.{field} is a {type(got).__name__} that does not match this planner's "
                f"(task {task_name!r}, a {type(want).__name__}): {fix}"
            )
        for (path, leaf), expected in zip(got_leaves, want_leaves, strict=True):
            if leaf is None or isinstance(leaf, (str, bytes, dict)):
                raise HyperparameterError(
                    f"{name}.{field}{jax.tree_util.keystr(path)} must be an array, got "
                    f"{describe(leaf)}: {fix}"
                )
            shape, dtype = _leaf(leaf)
            if (shape, dtype) != _leaf(expected):
                raise HyperparameterError(
                    f"{name}.{field}{jax.tree_util.keystr(path)} has shape {shape} {dtype}, but "
                    f"this planner's (task {task_name!r}) is {_leaf(expected)[0]} "
                    f"{_leaf(expected)[1]}: {fix}"
                )


def plant_vector(name: str, value: Any, length: int, what: str, dtype) -> Any:
    """The plant state ``value`` as a (length,) array of ``dtype``: a real vector of exactly
    that shape (lists accepted, a (1, n) array refused), finite where its values are known."""
    expected = f"a real vector of shape ({length},) ({what})"
    if traced(value):
        if tuple(value.shape) != (length,) or not np.issubdtype(value.dtype, np.number):
            raise HyperparameterError(f"{name} must be {expected}, got {describe(value)}")
        return value.astype(dtype)
    given = value
    if not hasattr(value, "dtype"):
        array = validate.real_array(value) if isinstance(value, (list, tuple)) else None
        if array is None:
            raise HyperparameterError(f"{name} must be {expected}, got {describe(given)}")
        value = array
    real = np.issubdtype(value.dtype, np.floating) or np.issubdtype(value.dtype, np.integer)
    if not real or tuple(value.shape) != (length,):
        raise HyperparameterError(f"{name} must be {expected}, got {describe(given)}")
    host = np.asarray(value)
    if not np.isfinite(host).all():
        bad = int(np.flatnonzero(~np.isfinite(host))[0])
        raise HyperparameterError(
            f"{name} is not finite ({name}[{bad}] = {host[bad]}): a plan from it would be "
            "meaningless; reset the plant, or stop the episode"
        )
    return host.astype(dtype)


def count(name: str, value: Any, minimum: int, *, optional: bool = True) -> Any:
    """An integer count >= ``minimum`` (None where ``optional``; a traced scalar passes)."""
    if (optional and value is None) or traced(value):
        return value
    if hasattr(value, "shape") and np.shape(value) == () and np.issubdtype(value.dtype, np.integer):
        value = int(value)
    return validate.integer(name, value, minimum)


def scalar(name: str, value: Any, what: str, *, minimum: float | None = None) -> Any:
    """A finite real scalar (>= ``minimum`` where given), as a float; a traced scalar passes."""
    if traced(value):
        if np.shape(value) != ():
            raise HyperparameterError(f"{name} must be a scalar ({what}), got {describe(value)}")
        return value
    real = validate.is_number(value) or (
        hasattr(value, "dtype") and np.shape(value) == () and value.dtype.kind in "fiu"
    )
    bound = "" if minimum is None else f" >= {minimum:g}"
    if not real or not np.isfinite(float(value)) or (minimum is not None and value < minimum):
        shown = repr(value) if validate.is_number(value) else describe(value)
        raise HyperparameterError(f"{name} must be a finite number{bound} ({what}), got {shown}")
    return float(value)


def step_info(value: Any, name: str = "info") -> None:
    """``HyperparameterError`` unless ``value`` is a ``StepInfo`` (from ``step``/``summarize``)."""
    if not isinstance(value, StepInfo):
        raise HyperparameterError(
            f"{name} must be a StepInfo (the third value of planner.step, or planner.summarize), "
            f"got {describe(value)}"
        )


def diagnostics(value: Any, name: str = "diagnostics") -> None:
    """``HyperparameterError`` unless ``value`` is an ``IterationInfo`` (from ``optimize``)."""
    if not isinstance(value, IterationInfo):
        raise HyperparameterError(
            f"{name} must be an IterationInfo (the second value of planner.optimize or "
            f"run_chunks), got {describe(value)}"
        )
