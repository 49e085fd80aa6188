"""Traced programs kept between runs of the command: the MPC step, exported once, read back.

JAX's persistent compilation cache (``cli._main._enable_compilation_cache``) keeps XLA's
compiled executables, but every process still traces and lowers each program again: for the
Dubins car's MPC step on the 2-core CPU that was 4.7 s of tracing and 1.6 s of lowering of a
6.7 s warm start. Here the step a command runs (``Planner.step``; ``Planner.replan`` for
``--realtime``) is exported with ``jax.export`` the first time and stored under
``<cache>/programs/<key>.jax``; a later run of the same configuration reads it back and calls it
(``jax.jit(exported.call)``: tracing that is one call), and its compiled form comes from the
persistent cache as before.

The key is the SHA-256 of everything the program depends on: the run's configuration (the task
file's and the MJCF's hashes, every option: ``cli._reproduce.config_fields``), the compiled
model itself (``mj_saveModel``: included files and meshes too), the source of every module of
this package, the versions of Python, JAX, jaxlib, MuJoCo and MJX, the device kind and count,
the JAX options that change a trace (x64, matmul precision), and the arguments' tree, shapes,
dtypes and shardings. Any change is a new key (a new file); nothing is ever read for another
configuration. A file that cannot be read or called is ignored (and replaced), never fatal.
``MJX_MPPI_COMPILATION_CACHE=off`` turns this off with the compilation cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

# What the stored file holds besides the serialized export: a format marker.
_FORMAT = "mjx-mppi-program-1"


def _source_hash() -> str:
    """SHA-256 of every Python file of this package (a development tree changes without its
    version number)."""
    root = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _model_hash(mj_model) -> str:
    """SHA-256 of the compiled MuJoCo model (everything the MJCF and its includes compiled to)."""
    import mujoco

    buffer = np.zeros(mujoco.mj_sizeModel(mj_model), np.uint8)
    mujoco.mj_saveModel(mj_model, None, buffer)
    return hashlib.sha256(buffer.tobytes()).hexdigest()


def _signature(args) -> str:
    """The arguments' tree and, per leaf, shape, dtype, weak type and sharding."""
    import jax

    leaves, tree = jax.tree.flatten(args)
    # A node's static fields may print as objects at an address (MJX's contact metadata: arrays
    # of the model, which the key holds through the model's hash): the address goes.
    parts = [re.sub(r" object at 0x[0-9a-fA-F]+", "", str(tree))]
    for leaf in leaves:
        aval = jax.typeof(leaf) if hasattr(jax, "typeof") else jax.core.get_aval(leaf)
        sharding = getattr(leaf, "sharding", None)
        parts.append(f"{aval} {getattr(aval, 'weak_type', '')} {sharding}")
    return "\n".join(parts)


def program_key(name: str, planner, args, fields: dict) -> str:
    """The file name (a SHA-256) of program ``name`` of ``planner`` called with ``args``."""
    import jax
    import jaxlib
    import mujoco

    device = jax.devices()[0]
    parts = {
        "format": _FORMAT,
        "name": name,
        "fields": fields,
        "model": _model_hash(planner.task.mj_model),
        "planning_model": _model_hash(planner.task.planning_mj_model),
        "source": _source_hash(),
        "python": sys.version,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "mujoco": mujoco.__version__,
        "platform": device.platform,
        "device_kind": getattr(device, "device_kind", ""),
        "device_count": jax.device_count(),
        "x64": bool(jax.config.jax_enable_x64),
        "precision": str(jax.config.jax_default_matmul_precision),
        "arguments": _signature(args),
    }
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class ExportedCall:
    """A stored program in a ``Checked`` function's place: the arguments flattened, the exported
    function called (jitted once), the outputs unflattened. Arguments of another tree go to the
    original jitted function (a call this program was not made for)."""

    def __init__(self, exported, in_tree, out_tree, original):
        import jax

        self._call = jax.jit(exported.call)
        self._in_tree, self._out_tree, self._original = in_tree, out_tree, original
        # An exported program's outputs are committed to its device; inputs that are not (a
        # fresh state, host arrays) would make the next call, on its own outputs, compile
        # again. On one device every input is committed to it, so every call is alike.
        self._device = jax.devices()[0] if exported.nr_devices == 1 else None

    def _place(self, leaves):
        """``leaves`` committed to the program's device on one device (else as they are)."""
        import jax

        return leaves if self._device is None else jax.device_put(leaves, self._device)

    def __call__(self, *args):
        import jax

        leaves, tree = jax.tree.flatten(args)
        if tree != self._in_tree:
            return self._original(*args)
        return jax.tree.unflatten(self._out_tree, self._call(*self._place(leaves)))

    def __getattr__(self, name: str):
        return getattr(self._original, name)

    def compiled_for(self, *args):
        """This call compiled now for ``args`` (placed as ``__call__`` places them): a callable
        of the same arguments that compiles nothing when called."""
        import jax

        compiled = self._call.lower(*self._place(jax.tree.leaves(args))).compile()

        def call(*later):
            return jax.tree.unflatten(
                self._out_tree, compiled(*self._place(jax.tree.leaves(later)))
            )

        return call


def _export(function, args, static: dict[int, Any] | None = None):
    """(exported, in_tree, out_tree) of the pure ``function`` (a ``Checked``'s ``__wrapped__``)
    at ``args``, the arguments at the positions of ``static`` fixed to its values (what jit takes
    as static)."""
    import jax
    from jax import export

    static = static or {}
    leaves, in_tree = jax.tree.flatten(args)
    trees = {}

    def flat(*flat_leaves):
        traced = list(jax.tree.unflatten(in_tree, flat_leaves))
        for position, value in static.items():
            traced.insert(position, value)
        out = function(*traced)
        out_leaves, trees["out"] = jax.tree.flatten(out)
        return out_leaves

    exported = export.export(jax.jit(flat))(*leaves)
    return exported, in_tree, trees["out"]


class StoredOnFirstCall:
    """A ``Checked`` function's jitted function that, at its first call with a new argument
    structure (tree, shapes and dtypes, and the values of the static positions), reads the
    program for it from the store or exports and stores it, then calls that (``ExportedCall``).
    For the programs whose arguments are easiest known at the call (``plan``'s): a failure to
    read or store falls back to the original jitted function, never an error."""

    def __init__(self, planner, name: str, fields: dict, directory: Path, static=()):
        checked = getattr(planner, name)
        self._planner, self._name, self._fields, self._directory = planner, name, fields, directory
        self._static, self._checked, self._original = tuple(static), checked, checked._jitted
        self._programs: dict[Any, Any] = {}
        self.outcomes: list[str] = []

    def __call__(self, *args):
        import jax

        static = {i: args[i] for i in self._static if i < len(args)}
        dynamic = tuple(a for i, a in enumerate(args) if i not in static)
        leaves, tree = jax.tree.flatten(dynamic)
        shapes = tuple(
            (getattr(x, "shape", None), str(getattr(x, "dtype", type(x)))) for x in leaves
        )
        signature = (tree, shapes, tuple(sorted(static.items())))
        if signature not in self._programs:
            self._programs[signature] = self._load(dynamic, static)
        call = self._programs[signature]
        return call(*dynamic) if call is not self._original else call(*args)

    def _load(self, dynamic, static):
        """The program for these arguments: read, or exported and stored, else the original."""
        fields = {**self._fields, "static": {str(k): repr(v) for k, v in static.items()}}
        path = self._directory / f"{program_key(self._name, self._planner, dynamic, fields)}.jax"
        call, outcome = _read_or_store(
            path, self._checked.__wrapped__, dynamic, static, self._original
        )
        self.outcomes.append(outcome)
        return call

    def __getattr__(self, name: str):
        return getattr(self._original, name)


def _read(path: Path, original):
    """(the stored program at ``path``, "read"), or (None, why not)."""
    from jax import export

    if not path.is_file():
        return None, "absent"
    try:
        blob = pickle.loads(path.read_bytes())
        if blob["format"] == _FORMAT:
            exported = export.deserialize(bytearray(blob["exported"]))
            return ExportedCall(exported, blob["in_tree"], blob["out_tree"], original), "read"
    except Exception as exc:  # noqa: BLE001 - a bad file is replaced, never fatal
        print(f"mjx-mppi: stored program {path.name} unusable ({exc}); tracing", file=sys.stderr)
    return None, "unusable"


def _read_or_store(path: Path, function, args, static, original):
    """(the program at ``path`` (``_read``), else ``function`` exported at ``args`` and stored
    there (``_store``); what happened)."""
    call, outcome = _read(path, original)
    if call is None:
        call, outcome = _store(path, function, args, static, original)
    return call, outcome


def _store(path: Path, function, args, static, original):
    """(the program exported at ``args`` and stored at ``path``, "stored"), or (``original``,
    why it was not stored)."""
    try:
        exported, in_tree, out_tree = _export(function, args, static)
        blob = {
            "format": _FORMAT,
            "exported": bytes(exported.serialize()),
            "in_tree": in_tree,
            "out_tree": out_tree,
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, delete=False, suffix=".tmp") as handle:
            handle.write(pickle.dumps(blob))
        os.replace(handle.name, path)
    except Exception as exc:  # noqa: BLE001 - not exportable: the ordinary jitted function
        return original, f"not stored ({type(exc).__name__}: {exc})"
    return ExportedCall(exported, in_tree, out_tree, original), "stored"


def use_stored_program(planner, name: str, args, fields: dict, directory: Path | None) -> str:
    """Put program ``name`` (``"step"`` or ``"replan"``) of ``planner`` for ``args`` in place
    from ``directory`` (exporting and storing it first when absent). Returns what happened:
    ``"read"``, ``"stored"``, or why neither (``"off"``, an error)."""
    if directory is None:
        return "off"
    checked = getattr(planner, name)
    path = directory / f"{program_key(name, planner, args, fields)}.jax"
    original = checked._jitted
    checked._jitted, outcome = _read_or_store(path, checked.__wrapped__, args, {}, original)
    return outcome


def cache_location() -> Path | None:
    """The command's cache folder: ``MJX_MPPI_COMPILATION_CACHE``, default
    ``~/.cache/mjx_mppi/jax``; None when it is ``off``. JAX's compilation cache is there
    (``cli._main``), the stored programs in its ``programs/``."""
    location = os.environ.get(
        "MJX_MPPI_COMPILATION_CACHE", str(Path.home() / ".cache" / "mjx_mppi" / "jax")
    )
    return None if location.lower() == "off" else Path(location)


def program_directory() -> Path | None:
    """Where programs are kept: ``programs/`` beside the compilation cache, None when it is off."""
    location = cache_location()
    return None if location is None else location / "programs"


# The programs of a ``plan`` command, each with the positions of its static arguments.
PLAN_PROGRAMS = {"optimize": (1,), "choose": (), "local_lipschitz": ()}


def _program_fields(config_fields: dict) -> dict[str, Any]:
    """What of a run's configuration a program depends on (``config_fields``'s): the task file's
    and the MJCF's hashes, the task settings, every planner option but the seed."""
    config = config_fields["config"]
    fields: dict[str, Any] = {
        k: config[k] for k in ("task_sha256", "model_sha256", "task_settings")
    }
    fields["planner"] = {k: v for k, v in config["planner"].items() if k != "seed"}
    return fields


def prepare_plan(run, config_fields: dict) -> dict[str, StoredOnFirstCall]:
    """Put ``StoredOnFirstCall`` in place of the jitted functions a ``plan`` command runs
    (``PLAN_PROGRAMS``); {} when the store is off. Each wrapper's ``outcomes`` say what its
    first calls did."""
    directory = program_directory()
    if directory is None:
        return {}
    fields, wrappers = _program_fields(config_fields), {}
    for name, static in PLAN_PROGRAMS.items():
        wrapper = StoredOnFirstCall(run.planner, name, fields, directory, static)
        getattr(run.planner, name)._jitted = wrappers[name] = wrapper
    return wrappers


def prepare_mjx_episode(run, config_fields: dict) -> str:
    """The MJX plant's whole episode (one program, ``mpc._mjx_plant.make_episode``) from the
    store, or exported and stored, then compiled and put in place (``put_episode_program``);
    the key adds the closed-loop options but the first mean (an input) to ``_program_fields``."""
    from mjx_mppi.mpc import _mjx_plant

    directory = program_directory()
    if directory is None:
        return "episode: off"
    planner, config = run.planner, run.mpc_config
    fields = _program_fields(config_fields)
    fields["mpc"] = {k: v for k, v in config_fields["config"]["mpc"].items() if k != "initial_mean"}
    args = _mjx_plant.episode_inputs(planner, config)
    path = directory / f"{program_key('episode', planner, args, fields)}.jax"
    episode = _mjx_plant.make_episode(planner, config)
    call, outcome = _read_or_store(path, episode, args, {}, None)
    if call is None:
        return f"episode: {outcome}"
    _mjx_plant.put_episode_program(planner, config, call.compiled_for(*args))
    return f"episode: {outcome}"


def prepare_mpc(run, config_fields: dict) -> str:
    """Put the program an ``mpc`` command runs in place from the store (``use_stored_program``):
    ``step`` on the C MuJoCo plant, ``replan`` with ``--realtime``, nothing for the MJX plant
    (its episode is one program of its own). The key leaves out what is data, not program: the
    seed, the closed-loop options, the output options."""
    planner, mpc = run.planner, run.mpc_config
    if mpc.plant != "mujoco":
        return prepare_mjx_episode(run, config_fields)
    fields = _program_fields(config_fields)
    state = planner.init()  # the shapes of the episode's state (init is compiled anyway)
    qpos, qvel = np.asarray(state.qpos0), np.asarray(state.qvel0)
    limit = () if planner.sampling.deadline_ms is None else (1,)
    name, args = (
        ("replan", (state, qpos, qvel, 0.0, *limit))
        if mpc.realtime
        else ("step", (state, qpos, qvel, *limit))
    )
    return f"{name}: {use_stored_program(planner, name, args, fields, program_directory())}"
