"""What a run needs to be run again, and ``mjx-mppi rerun SUMMARY.json``.

Every JSON summary holds, besides its results:

- ``config``: the command, the task as given and the file it resolved to (with the SHA-256 of
  the task file and of its MJCF), the command line's own options (outputs left out), and the
  fully resolved settings: the task's (horizon, control period, control mode), every
  ``[planner]`` option (seed, num_samples and temperature included) and, for ``mpc``, every
  ``[mpc]`` option;
- ``versions``: Python, mjx_mppi and the stack (mujoco, mujoco-mjx, jax, jaxlib, numpy, and
  rerun-sdk / warp-lang where installed);
- ``device``: JAX's backend, the device kind and count, and the host's CPU model.

The recording carries the same three as recording properties (``Recorder.log_properties``).
``mjx-mppi rerun SUMMARY.json`` runs the command again from the same task file (refused, in one
line, when the task file or its MJCF changed since: their SHA-256 differ) with the same options
and the outputs given to ``rerun``; on the same stack and device it writes the same JSON apart
from the times and the output paths (tests/test_cli.py). No JAX here until a run starts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

from mjx_mppi.cli._summary import CliError

# The command line's output options, with the number of values each takes ("?": optional).
OUTPUT_OPTIONS = {"--json": 1, "--record": 1, "--connect": "?", "--force": 0, "--quiet": 0}
_STACK = ("mjx-mppi", "mujoco", "mujoco-mjx", "jax", "jaxlib", "numpy", "rerun-sdk", "warp-lang")


def without_outputs(options: list[str]) -> list[str]:
    """``options`` (command-line tokens) less the output options and their values."""
    return without_options(options, OUTPUT_OPTIONS)


def without_options(options: list[str], arities: dict[str, int | str]) -> list[str]:
    """``options`` (command-line tokens) less the options named in ``arities`` and their values
    (``arities``: option -> the number of values it takes, 0 or 1, or "?" for an optional one);
    ``--name=value`` and ``--name value`` alike."""
    kept, skip = [], 0
    for i, token in enumerate(options):
        if skip:
            skip -= 1
            continue
        name = token.split("=", 1)[0]
        if name in arities:
            takes = arities[name]
            if "=" not in token:
                nxt = options[i + 1] if i + 1 < len(options) else None
                skip = 1 if takes == 1 or (takes == "?" and nxt and not nxt.startswith("-")) else 0
            continue
        kept.append(token)
    return kept


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _plain(value: Any) -> Any:
    """``value`` as JSON data: dataclasses as dicts, arrays and tuples as lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist"):
        return value.tolist()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def versions() -> dict[str, str | None]:
    """Python's version and each package of the stack's (None where not installed)."""
    found = {"python": platform.python_version()}
    for name in _STACK:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def device() -> dict:
    """JAX's backend, its first device's kind, the device count and the host's CPU model."""
    import jax

    first = jax.devices()[0]
    return {
        "backend": jax.default_backend(),
        "device_kind": first.device_kind,
        "device_count": jax.device_count(),
        "cpu": _cpu_model(),
    }


def config_fields(args, run) -> dict:
    """The summary's ``config``, ``versions`` and ``device`` (module docstring)."""
    from mjx_mppi._settings import flat_options
    from mjx_mppi.tasks._file import task_files

    planner = run.planner
    task_file, model = task_files(args.task)
    config = {
        "command": args.command,
        "task": args.task,
        "task_file": str(Path(task_file).resolve()),
        "task_sha256": _sha256(Path(task_file)),
        "model_sha256": _sha256(Path(model)),
        "options": without_outputs(args.options),
        "task_settings": {
            "horizon": run.task.horizon,
            "control_period": run.task.control_period,
            "control_bounds": run.task.control_bounds,
            "planning_model": dict(run.task.planning_options),
        },
        "planner": _plain(flat_options(planner.algorithm, planner.sampling, planner.execution)),
    }
    if run.mpc_config is not None:
        config["mpc"] = _plain(run.mpc_config)
    return {"config": config, "versions": versions(), "device": device()}


def rerun_argv(args) -> list[str]:
    """The command line that runs ``args.summary`` (a JSON summary of this tool) again with the
    outputs given to ``rerun``; ``CliError`` (one line) for a file that is not such a summary or
    a task that changed since."""
    path = Path(args.summary)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or "not valid JSON"
        raise CliError(
            f"rerun {args.summary}: cannot be read ({reason}); give a summary written by --json"
        ) from None
    config = data.get("config") if isinstance(data, dict) else None
    if (
        not isinstance(config, dict)
        or not {"command", "task", "task_file", "options"} <= config.keys()
    ):
        raise CliError(
            f"rerun {args.summary}: not a JSON summary with its configuration (written by "
            "mjx-mppi --json since summaries hold it); run the command itself again"
        )
    task_file = Path(config["task_file"])
    from mjx_mppi.tasks._file import resolve_task_path, task_files

    try:
        current, model = task_files(task_file)
        changed = [
            label
            for label, file, digest in (
                ("task file", current, config.get("task_sha256")),
                ("MJCF", model, config.get("model_sha256")),
            )
            if _sha256(Path(file)) != digest
        ]
    except (OSError, KeyError, ValueError) as exc:
        raise CliError(
            f"rerun {args.summary}: its task file {task_file} cannot be read ({exc}); restore it"
        ) from None
    if changed:
        raise CliError(
            f"rerun {args.summary}: the {' and the '.join(changed)} of {task_file} changed since "
            "the run (SHA-256 differs); restore them, or run the command anew"
        )
    # The task as given where it still names the same file (the summaries then match), else the
    # resolved path.
    try:
        same = Path(resolve_task_path(config["task"])).resolve() == task_file
    except Exception:  # noqa: BLE001 - a name that no longer resolves: use the path
        same = False
    task = config["task"] if same else str(task_file)
    outputs = []
    for option in ("json", "record"):
        if getattr(args, option) is not None:
            outputs += [f"--{option}", getattr(args, option)]
    outputs += ["--force"] * args.force + ["--quiet"] * args.quiet
    return [config["command"], task, *config["options"], *outputs]
