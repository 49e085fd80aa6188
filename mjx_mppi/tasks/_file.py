"""Task files: a TOML file beside an MJCF model, and the bundled tasks in ``models/``.

Schema (every key optional unless marked; unknown keys are errors)::

    model = "scene.xml"          # required: MJCF path, relative to the task file
    horizon = 10                 # required (or [controls] horizon_seconds): T, number of control
    steps
    body = "car"                 # body whose path is drawn and whose geoms meet obstacles
    [fixed_controls]  forward = 4.0      # actuators held at a value: not decision variables
    [start]     qpos = [...], qvel = [...]                  # default: the model's qpos0, zeros
                ctrl = [...]     # nominal controls, the first mean: (nu,) held, or (T, nu) rows
    [cost]      qpos_target, qvel_target, qpos_weight, qvel_weight,
                terminal_qpos_weight, terminal_qvel_weight  # length nq / nv
                control_weight                              # length = number of decision actuators
    [[cost.site]]   name = "fingertip", target = [x, y, z] | target_site | target_body | mocap
                    | target = { geom | site | body = "name" }  # read from the scene,
                    weight = w or [wx, wy, wz], terminal_weight     # also [[cost.body]]; several
    [[cost.joint]]  name = "hinge", target (the joint's qpos), weight (per dof), terminal_weight,
                    velocity_target, velocity_weight                # any joint type
    [[cost.distance]] name = "clear", geoms | prefixes = [...], others | other_prefixes = [...],
                    margin = 0.05, weight = 100.0    # w sum_t max(0, margin - d_t)^2, soft
    [trace]     sites = [...], bodies = [...], sensors = [...]  # more for a custom cost to read
    [bounds]    qpos_lower, qpos_upper, qvel_lower, qvel_upper  (inf allowed)
                controls = "reject" | "clip"
    [obstacles] geoms = [names], prefixes = [name prefixes], margin = 0.0
    [controls]  period = 1       # simulation steps (MJCF timesteps) each control is held for
                horizon_seconds = 1.0  # instead of horizon: a whole number of control periods
                spline = "zero" | "linear" | "cubic", knots = 8   # the planner's decision knots
                                 # (SamplingConfig.spline / knots; knots unset: one per control
                                 step)
    [planner]   how to plan it: the algorithm, its hyperparameters, what to sample, how to execute
    [mpc]       the receding-horizon loop; goal = { site = "fingertip", tolerance = 0.02 } (or
                body = ..., or qpos = [indices])
                (both read by ``mjx_mppi.load_settings``, not by ``load_task``: they are not part
                of the task; ``[planner] backend`` also names the backend the model is checked for)
    [randomize] variants = 8, seed = 0, risk = "mean" | "worst" | "cvar" | "entropic",
                alpha (cvar, in (0, 1]), beta (entropic, > 0)   # plan over R model variants
    [[randomize.mass]]      body = "ball" (or prefix = "..."), lower = 0.5, upper = 2.0   # scale
    [[randomize.friction]]  geom = "ball", lower = 0.3, upper = 1.0        # sliding coefficient
    [[randomize.size]]      geom = "post", lower = 0.9, upper = 1.1        # scale
    [[randomize.position]]  prefix = "pillar_", lower = [-0.1, -0.1, 0], upper = [0.1, 0.1, 0]
                (``mjx_mppi.tasks._randomize``: a world-frame shift of static geoms, in metres)

Every field of the task is validated by ``make_task``, whose ``TaskError`` names the file.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mjx_mppi import _validate as validate
from mjx_mppi._errors import TaskError
from mjx_mppi._outputs import path_kind, shorten
from mjx_mppi.tasks._task import BOUND_VECTORS, COST_VECTORS, CostFn, Task, make_task

SCHEMA: dict[str | None, set[str]] = {
    None: {
        "model",
        "horizon",
        "body",
        "fixed_controls",
        "start",
        "cost",
        "bounds",
        "obstacles",
        "planner",
        "mpc",
        "trace",
        "controls",
        "randomize",
    },
    "controls": {"period", "horizon_seconds", "spline", "knots"},
    "start": {"qpos", "qvel", "ctrl"},
    "cost": {*COST_VECTORS, "site", "body", "joint", "distance", "contact"},
    "trace": {"sites", "bodies", "sensors"},
    "bounds": {*BOUND_VECTORS, "controls"},
    "obstacles": {"geoms", "prefixes", "margin"},
}

# make_task's argument for each task-file key that is not named alike.
_ARGUMENT = {
    ("start", "qpos"): "qpos0",
    ("start", "qvel"): "qvel0",
    ("start", "ctrl"): "ctrl0",
    ("bounds", "controls"): "control_bounds",
    ("obstacles", "geoms"): "obstacle_geoms",
    ("obstacles", "prefixes"): "obstacle_prefixes",
    ("obstacles", "margin"): "obstacle_margin",
}


# make_task arguments that load_task's callers may set instead of the file.
_OVERRIDABLE = ("horizon", "control_bounds", "control_period", "backend")


def models_dir() -> Path:
    """The folder of bundled models (installed as the package ``mjx_mppi.models``)."""
    import importlib.resources

    try:
        return Path(str(importlib.resources.files("mjx_mppi.models")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "models"


def bundled_tasks() -> list[str]:
    """Names of the bundled tasks, loadable with ``load_task(name)``."""
    return sorted(p.stem for p in models_dir().glob("*.toml"))


def resolve_task_path(name_or_path: str | Path) -> Path:
    """Map a bundled task name or a path to a task file, raising ``TaskError`` (one line: what
    the path is, and what to pass instead) for anything that is not a readable regular file.

    A bare name (no ``.toml``, no directory part) is a bundled task unless a regular file of
    that name exists here; a directory of that name does not shadow the bundled task. The
    path's kind is read with ``os.stat``, never by opening it (a FIFO would block)."""
    path = Path(name_or_path)
    bare = path.suffix != ".toml" and path.parent == Path(".")
    bundled = models_dir() / f"{path.name}.toml"
    kind = path_kind(path)
    if bare and kind != "a regular file":
        if path_kind(bundled) == "a regular file":
            return bundled
        if kind == "missing":
            raise TaskError(
                f"unknown task {str(name_or_path)!r}: not a file and not a bundled task; "
                f"bundled tasks are {bundled_tasks()}"
            )
    if kind == "a regular file":
        if not os.access(path, os.R_OK):
            raise TaskError(
                f"task file {str(path)!r} cannot be read (permission denied); make it readable"
            )
        return path
    fix = f"pass an existing .toml task file or one of the bundled task names {bundled_tasks()}"
    if kind == "missing":
        raise TaskError(f"task file {str(path)!r} does not exist; {fix}")
    if kind == "a directory":
        inside = sorted(p.name for p in path.glob("*.toml"))[:5]
        raise TaskError(
            f"task file {str(path)!r} is a directory, not a task file; pass the .toml file in it"
            + (f" (it holds {', '.join(inside)})" if inside else "")
        )
    if kind.startswith("too long"):
        raise TaskError(f"task file path {shorten(path)!r} is {kind}; use a shorter path")
    raise TaskError(f"task file {shorten(path)!r} is {kind}, not a regular file; {fix}")


def task_files(name_or_path: str | Path) -> tuple[Path, Path]:
    """(the task file, its MJCF file) of a task that `load_task` accepted: the files a run
    reads, which no output may overwrite."""
    path = resolve_task_path(name_or_path)
    with open(path, "rb") as f:
        return path, path.parent / tomllib.load(f)["model"]


def load_task(name_or_path: str | Path, *, cost: CostFn | None = None, **overrides: Any) -> Task:
    """Load a task from a TOML file, or a bundled task by name (e.g. ``"double_integrator"``).

    ``cost`` optionally replaces the file's whole cost with a JAX function ``cost(traj)`` or
    ``cost(traj, params)`` of a ``Trajectory`` returning a scalar. ``overrides`` replace the
    file's values of these ``make_task`` arguments: ``horizon``, ``control_bounds``,
    ``control_period`` and ``backend`` (the CLI's ``--horizon``, ``--controls``,
    ``--control-period`` and ``--backend``; a horizon in steps replaces the file's
    ``horizon_seconds``; ``backend``, the MJX backend the model is checked for, defaults to the
    file's ``[planner] backend``); None keeps the file's. The file's ``[planner]`` and ``[mpc]``
    tables are how to plan the task, not the task: ``load_settings`` reads them.
    """
    unknown = sorted(set(overrides) - set(_OVERRIDABLE))
    if unknown:
        raise TaskError(
            f"load_task: cannot override {unknown[0]!r}; overridable are {list(_OVERRIDABLE)}"
        )
    path, raw = read_task_file(name_or_path)
    where = str(path)
    _check_keys(raw, where)
    if "model" not in raw:
        raise TaskError(
            f"{where}: missing required key 'model' (the MJCF file, relative to the task file)"
        )
    if not isinstance(raw["model"], str):
        raise TaskError(
            f"{where}: 'model' must be a string path to an MJCF file, got {raw['model']!r}"
        )
    controls = raw.get("controls", {})
    if "horizon" not in raw and "horizon_seconds" not in controls:
        raise TaskError(
            f"{where}: missing required key 'horizon' (number of control steps T; or [controls] "
            "horizon_seconds)"
        )
    planner = raw.get("planner", {})
    arguments: dict[str, Any] = {
        "backend": planner.get("backend"),
        "planning_model": planner.get("model"),
    }
    for section in ("start", "cost", "bounds", "obstacles"):
        for key, value in raw.get(section, {}).items():
            arguments[_ARGUMENT.get((section, key), key)] = value
    for key, argument in (
        ("site", "sites"),
        ("body", "bodies"),
        ("joint", "joints"),
        ("distance", "distances"),
        ("contact", "contacts"),
    ):
        if key in arguments:
            arguments[argument] = arguments.pop(key)
    arguments.update({k: v for k, v in overrides.items() if v is not None})
    horizon = arguments.pop("horizon", raw.get("horizon"))
    return make_task(
        path.parent / raw["model"],
        horizon=horizon,
        horizon_seconds=None
        if overrides.get("horizon") is not None
        else controls.get("horizon_seconds"),
        control_period=arguments.pop("control_period", controls.get("period", 1)),
        body=raw.get("body"),
        fixed_controls=raw.get("fixed_controls"),
        cost=cost,
        trace=raw.get("trace"),
        randomize=raw.get("randomize"),
        name=path.stem,
        source=where,
        **arguments,
    )


def _check_keys(raw: Mapping[str, Any], where: str) -> None:
    """Unknown keys and non-table sections, named with the allowed keys."""
    for key in raw:
        if key not in SCHEMA[None]:
            raise TaskError(
                f"{where}: unknown key {key!r}; allowed top-level keys are {sorted(SCHEMA[None])}"
            )
    for section in (
        "start",
        "cost",
        "bounds",
        "obstacles",
        "planner",
        "mpc",
        "fixed_controls",
        "trace",
        "controls",
    ):
        if section in raw and not isinstance(raw[section], dict):
            raise TaskError(f"{where}: [{section}] must be a table, got {raw[section]!r}")
    for section, allowed in SCHEMA.items():
        if section is not None:
            validate.known_keys(raw.get(section, {}), allowed, where, f"[{section}]")


def read_task_file(name_or_path) -> tuple[Path, dict]:
    """(the path, its TOML tables) of a task file or a bundled task's name (``TaskError`` for a
    file that is not found or not valid TOML)."""
    path = resolve_task_path(name_or_path)
    try:
        with open(path, "rb") as f:
            return path, tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise TaskError(
            f"{path}: not valid TOML ({exc}); fix the syntax of the task file"
        ) from None
