"""The MJCF a task can use: one MuJoCo compiles (``load_model``) and MJX can simulate.

``mjx.put_model`` (mujoco-mjx 3.17, the JAX implementation) raises a bare
``NotImplementedError`` for a model it cannot simulate, and only when the first rollout is
built. ``check_mjx_support`` finds the same features when the task is loaded and raises one
``TaskError`` line naming each (where it is in the MJCF, by element name) and its fix. Flags
that only compute diagnostics MJX cannot (``energy``, ``fwdinv``) change no trajectory, so they
are cleared on a copy of the model (the task's own) with one ``MjxFlagWarning`` instead.

The rules read MJX's own enums of what it supports (``mujoco.mjx.SolverType``, ...), and its
geom-pair enumeration and collision table (``mujoco.mjx._src.collision_driver``, private to
the exact version pinned in pyproject.toml), so they follow MJX rather than a copy of it.
``put_model`` is the backstop: anything these rules miss still becomes a one-line
``TaskError``. tests/test_model_check.py checks every rule against ``mjx.put_model``.

A task for MJX's Warp backend (``check_mjx_support(..., backend="warp")``) is checked against
the same rules less ``WARP_SIMULATES`` (what MuJoCo Warp was measured to simulate as C MuJoCo
does, tests/test_warp.py), then against MuJoCo Warp's own ``put_model``; the JAX backend's
refusal of a model the Warp backend takes says so.

Models MuJoCo compiles but no planner can use are refused too: ``check_numbers`` (a timestep
that is not positive, a NaN anywhere; a NaN the compiler dropped is caught in ``load_model``),
``noslip_iterations`` (MJX's JAX step ignores it; Warp's backend does not), and
``check_nominal``: the nominal controls diverge in C MuJoCo from the start. C MuJoCo gives up on a
diverged state by resetting it (or zeroing
a huge control) with a warning; ``step_or_divergence`` reads that from the data's warning
counters, inside ``quiet_mujoco_warnings`` (no stderr, no MUJOCO_LOG.TXT), for this check and
for the C plant of an MPC episode.
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from pathlib import Path

import mujoco
import numpy as np

from mjx_mppi._errors import TaskError
from mjx_mppi._outputs import path_kind, shorten
from mjx_mppi.tasks import _backend as backends
from mjx_mppi.tasks import _terms as terms
from mjx_mppi.tasks._backend import BACKENDS

# Enable flags that only compute diagnostics (mjData.energy, mjData.solver_fwdinv): harmless to
# clear.
DIAGNOSTIC_FLAGS = (mujoco.mjtEnableBit.mjENBL_ENERGY, mujoco.mjtEnableBit.mjENBL_FWDINV)
_LISTED = 3  # geom pairs named in a message before "and N more"


class ModelWarning(UserWarning):
    """Something about the task's model a user should know, in one line (the command line
    prints it as ``mjx-mppi: warning: ...``): a compiler warning of MuJoCo, a cleared flag."""


class MjxFlagWarning(ModelWarning):
    """A flag MJX cannot take that changes no trajectory was cleared in the task's model."""


def load_model(model: str | Path | mujoco.MjModel, where: str) -> tuple[mujoco.MjModel, str]:
    """(the compiled model, where it came from); ``TaskError`` for a missing or rejected MJCF, or
    a model ``check_numbers`` refuses."""
    if isinstance(model, mujoco.MjModel):
        check_numbers(model, where)
        return model, where
    path = Path(model)
    kind = path_kind(path)
    if kind == "missing":
        raise TaskError(f"{where}: MJCF file {str(path)!r} does not exist; fix the 'model' path")
    if kind != "a regular file":
        raise TaskError(
            f"{where}: MJCF file {shorten(path)!r} is {kind}, not a readable file; fix the "
            "'model' path"
        )
    try:
        with quiet_mujoco_warnings() as messages:
            compiled = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        message = " ".join(str(exc).split())
        raise TaskError(f"{path}: MuJoCo rejected the MJCF: {message}") from None
    for message in messages:
        # MuJoCo's compiler drops a NaN attribute (a mass, say) for its default: never silently.
        if "NaN" in message:
            raise TaskError(
                f"{path}: the MJCF contains a NaN, which MuJoCo's compiler replaces by a default "
                f"({' '.join(message.split())}); give every attribute a number"
            )
        warnings.warn(
            f"{path}: MuJoCo warned while compiling: {' '.join(message.split())}",
            ModelWarning,
            stacklevel=2,
        )
    check_numbers(compiled, str(path))
    return compiled, str(path)


# The MjModel field prefixes whose rows are named MJCF elements (for NaN messages).
_FIELD_OBJECTS = {
    "body": ("body", mujoco.mjtObj.mjOBJ_BODY),
    "jnt": ("joint", mujoco.mjtObj.mjOBJ_JOINT),
    "geom": ("geom", mujoco.mjtObj.mjOBJ_GEOM),
    "site": ("site", mujoco.mjtObj.mjOBJ_SITE),
    "actuator": ("actuator", mujoco.mjtObj.mjOBJ_ACTUATOR),
    "tendon": ("tendon", mujoco.mjtObj.mjOBJ_TENDON),
    "sensor": ("sensor", mujoco.mjtObj.mjOBJ_SENSOR),
    "eq": ("equality", mujoco.mjtObj.mjOBJ_EQUALITY),
}


def _float_fields(obj) -> dict[str, np.ndarray]:
    """The float arrays and numbers of an ``MjModel`` or ``MjOption``, by attribute name."""
    fields = {}
    for name in dir(obj):
        value = None if name.startswith("_") else getattr(obj, name, None)
        if isinstance(value, np.ndarray) and value.dtype.kind == "f":
            fields[name] = value
        elif isinstance(value, float):
            fields[name] = np.asarray(value)
    return fields


def check_numbers(m: mujoco.MjModel, where: str) -> None:
    """Refuse a compiled model that cannot be stepped meaningfully, which MuJoCo's compiler
    accepts: a timestep that is not a positive finite number (0 reports a converged plan that
    never moves, a negative one runs backwards), or a NaN anywhere in the model (a mass, a gain,
    the gravity), named by field and element. ``TaskError``, one line."""
    if not (np.isfinite(m.opt.timestep) and m.opt.timestep > 0):
        raise TaskError(
            f'{where}: <option timestep="{m.opt.timestep:g}">: the timestep must be a positive '
            "number of "
            'seconds; set e.g. <option timestep="0.01"/>'
        )
    found = []
    for prefix, obj in (("opt.", m.opt), ("", m)):
        for name, value in _float_fields(obj).items():
            rows = (
                np.flatnonzero(np.isnan(value.reshape(len(value), -1)).any(axis=1))
                if value.ndim and value.size
                else []
            )
            if value.ndim == 0 and np.isnan(value):
                found.append(f"{prefix}{name}")
            elif len(rows):
                label, kind = (
                    _FIELD_OBJECTS.get(name.split("_")[0], (None, None))
                    if not prefix
                    else (None, None)
                )
                found.append(
                    f"{prefix}{name}[{rows[0]}]"
                    + (f" ({label} {_name(m, kind, rows[0])})" if kind is not None else "")
                )
    if found:
        more = f" and {len(found) - _LISTED} more fields" if len(found) > _LISTED else ""
        raise TaskError(
            f"{where}: the compiled model has NaN in {', '.join(found[:_LISTED])}{more}; give the "
            "MJCF "
            "attribute behind it a number"
        )


def _name(m: mujoco.MjModel, obj: mujoco.mjtObj, index: int) -> str:
    """``'name'`` of an MJCF element, or ``#index`` when it has none."""
    name = mujoco.mj_id2name(m, obj, int(index))
    return repr(name) if name else f"#{index}"


def _flag(bit) -> str:
    """The MJCF attribute of an enable flag: mjENBL_ENERGY -> ``energy``."""
    return bit.name.removeprefix("mjENBL_").lower()


def _enable_bits(flags: int) -> list[mujoco.mjtEnableBit]:
    """The enable flags set in ``flags``."""
    bits = (mujoco.mjtEnableBit(2**i) for i in range(int(mujoco.mjtEnableBit.mjNENABLE)))
    return [bit for bit in bits if flags & int(bit)]


def _option_problems(m: mujoco.MjModel, mjx, warp: bool) -> list[str]:
    """Integrator, solver, enable flags and fluid drag in ``<option>`` (``warp``: less what
    ``WARP_SIMULATES``)."""
    o, problems = m.opt, []
    if o.integrator not in set(mjx.IntegratorType):
        problems.append(
            f'<option integrator="{mujoco.mjtIntegrator(o.integrator).name[6:].lower()}">: '
            'use integrator="implicitfast" (or "Euler", "RK4")'
        )
    if o.solver not in set(mjx.SolverType):
        problems.append(
            f'<option solver="{mujoco.mjtSolver(o.solver).name[6:]}">: use solver="Newton" (or '
            '"CG")'
        )
    for bit in _enable_bits(o.enableflags):
        if bit not in set(mjx.EnableBit) and bit not in DIAGNOSTIC_FLAGS:
            problems.append(f'<flag {_flag(bit)}="enable"/>: remove it (MJX does not implement it)')
    if o.noslip_iterations > 0 and not warp:
        problems.append(
            f'<option noslip_iterations="{o.noslip_iterations}">: remove it (MJX has no noslip '
            "solver, "
            "so its rollouts would not match C MuJoCo's)"
        )
    fluid = o.density > 0 or o.viscosity > 0 or np.any(o.wind)
    if fluid and o.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST and not warp:
        problems.append(
            'fluid drag (<option density/viscosity/wind>) with integrator="implicitfast": '
            'use integrator="Euler" or "RK4", or remove density, viscosity and wind'
        )
    return problems


# (model field, MJX enum name, MuJoCo enum, element kind, object type, attribute, fix)
_ENUM_RULES = (
    (
        "actuator_trntype",
        "TrnType",
        mujoco.mjtTrn,
        "actuator",
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        "transmission",
        "use a joint, tendon or site transmission (MJX has no adhesion, i.e. body, or slider-crank "
        "transmission)",
    ),
    (
        "actuator_dyntype",
        "DynType",
        mujoco.mjtDyn,
        "actuator",
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        "dyntype",
        'use dyntype "none", "integrator", "filter", "filterexact" or "muscle" (MJX calls no user '
        "callbacks)",
    ),
    (
        "actuator_gaintype",
        "GainType",
        mujoco.mjtGain,
        "actuator",
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        "gaintype",
        'use gaintype "fixed", "affine" or "muscle" (MJX calls no user callbacks)',
    ),
    (
        "actuator_biastype",
        "BiasType",
        mujoco.mjtBias,
        "actuator",
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        "biastype",
        'use biastype "none", "affine" or "muscle" (MJX calls no user callbacks)',
    ),
    (
        "eq_type",
        "EqType",
        mujoco.mjtEq,
        "equality",
        mujoco.mjtObj.mjOBJ_EQUALITY,
        "type",
        "use a connect, weld, joint or tendon equality",
    ),
    (
        "sensor_type",
        "SensorType",
        mujoco.mjtSensor,
        "sensor",
        mujoco.mjtObj.mjOBJ_SENSOR,
        "type",
        "remove the sensor (MJX cannot compute it)",
    ),
    (
        "wrap_type",
        "WrapType",
        mujoco.mjtWrap,
        "tendon wrap",
        None,
        "type",
        "use site, sphere or cylinder wrapping",
    ),
)


# What MJX's JAX step refuses that MuJoCo Warp simulates as C MuJoCo does, each measured in
# tests/test_warp.py: at every step of a scene where the feature moves C MuJoCo's state by more
# than 1e-3 (with it against without) Warp stays within 1e-4 of C MuJoCo, and a distance sensor
# read by a cost gives C MuJoCo's cost within 1e-5. The rest of the JAX step's list stands for
# Warp too: not measured, refused by Warp's put_model, or measured wrong (an adhesion actuator:
# Warp's box sinks 0.001 in its first step, C MuJoCo's 0.004).
WARP_SIMULATES = (
    "noslip",
    "fluid drag under implicitfast",
    "condim 1 under the elliptic cone",
    "distance sensors (geomdist)",
)
_WARP_ENUM_VALUES = {"sensor_type": {int(mujoco.mjtSensor.mjSENS_GEOMDIST)}}


def _element_problems(m: mujoco.MjModel, mjx, warp: bool) -> list[str]:
    """Actuators, equalities, sensors and tendon wraps of a type MJX lacks; flex; plugins
    (``warp``: less what ``WARP_SIMULATES``)."""
    problems = []
    for field, mjx_enum, mj_enum, kind, obj, attribute, fix in _ENUM_RULES:
        supported = set(getattr(mjx, mjx_enum)) | (
            _WARP_ENUM_VALUES.get(field, set()) if warp else set()
        )
        for i, value in enumerate(getattr(m, field)):
            if int(value) not in supported:
                where = f"{kind} {_name(m, obj, i)}" if obj is not None else f"{kind} #{i}"
                problems.append(
                    f"{where} has {attribute} {mj_enum(value).name.split('_', 1)[1].lower()}: {fix}"
                )
    for i in range(m.nflex):
        problems.append(
            f"flex {_name(m, mujoco.mjtObj.mjOBJ_FLEX, i)}: remove it (MJX has no deformable "
            "bodies)"
        )
    for i in range(m.nplugin):
        problems.append(
            f"plugin instance {_name(m, mujoco.mjtObj.mjOBJ_PLUGIN, i)}: remove it (MJX runs no "
            "engine plugins)"
        )
    return problems


def _contact_sensor_problems(m: mujoco.MjModel) -> list[str]:
    """``<contact>`` sensors matching sites, bodies or subtrees, or reducing to a net force."""
    problems = []
    for i in np.flatnonzero(m.sensor_type == mujoco.mjtSensor.mjSENS_CONTACT):
        objects = {int(m.sensor_objtype[i]), int(m.sensor_reftype[i])}
        semantics = [
            kind
            for kind, obj in (
                ("site", mujoco.mjtObj.mjOBJ_SITE),
                ("body", mujoco.mjtObj.mjOBJ_BODY),
                ("subtree", mujoco.mjtObj.mjOBJ_XBODY),
            )
            if int(obj) in objects
        ]
        name = _name(m, mujoco.mjtObj.mjOBJ_SENSOR, i)
        if semantics:
            problems.append(
                f"contact sensor {name} matches a {semantics[0]}: match geoms instead (geom1=, "
                "geom2=)"
            )
        if m.sensor_intprm[i, 1] == 3:
            problems.append(
                f'contact sensor {name} with reduce="netforce": use reduce="mindist" or "maxforce"'
            )
    return problems


def _geom_label(m: mujoco.MjModel, g: int) -> str:
    """``type geom 'name'`` for a message."""
    return (
        f"{mujoco.mjtGeom(m.geom_type[g]).name[7:].lower()} geom "
        f"{_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}"
    )


def _collision_problems(m: mujoco.MjModel, warp: bool) -> list[str]:
    """Colliding geom pairs MJX has no collision function for, mesh/hfield pairs with a margin,
    and (not for ``warp``) condim-1 contacts under the elliptic cone."""
    from mjx_mppi._mjx import import_mjx

    import_mjx()
    from mujoco.mjx._src import collision_driver

    unsupported, margins, elliptic = [], [], []
    no_margin = {int(mujoco.mjtGeom.mjGEOM_MESH), int(mujoco.mjtGeom.mjGEOM_HFIELD)}
    for g1, g2, ip in collision_driver.geom_pairs(m):
        t1, t2 = int(m.geom_type[g1]), int(m.geom_type[g2])
        pair = f"{_geom_label(m, g1)} and {_geom_label(m, g2)}"
        if not collision_driver.has_collision_fn(t1, t2):
            unsupported.append(pair)
        margin = m.pair_margin[ip] if ip != -1 else m.geom_margin[g1] + m.geom_margin[g2]
        if no_margin & {t1, t2} and np.any(margin):
            margins.append(pair)
        condim = m.pair_dim[ip] if ip != -1 else _contact_condim(m, g1, g2)
        if m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and condim == 1 and not warp:
            elliptic.append(pair)
    problems = []
    for pairs, what, fix in (
        (
            unsupported,
            "contacts MJX cannot detect between",
            'give one geom of each pair contype="0" conaffinity="0", add an <exclude>, or use '
            "another shape",
        ),
        (
            margins,
            "a margin on mesh or height-field contacts between",
            'set margin="0" on those geoms (or the <pair>)',
        ),
        (
            elliptic,
            'condim="1" contacts under cone="elliptic" between',
            'use cone="pyramidal" or condim="3"',
        ),
    ):
        if pairs:
            more = f" and {len(pairs) - _LISTED} more pairs" if len(pairs) > _LISTED else ""
            problems.append(f"{what} {', '.join(pairs[:_LISTED])}{more}: {fix}")
    return problems


def _contact_condim(m: mujoco.MjModel, g1: int, g2: int) -> int:
    """condim of a g1-g2 contact as MuJoCo mixes it: the higher-priority geom's, else the larger."""
    p1, p2 = m.geom_priority[g1], m.geom_priority[g2]
    if p1 != p2:
        return int(m.geom_condim[g1 if p1 > p2 else g2])
    return int(max(m.geom_condim[g1], m.geom_condim[g2]))


def contact_sources(model: mujoco.MjModel):
    """Each way a contact can occur in ``model`` (contacts not disabled): explicit pairs, then
    each geom pair of different bodies that passes the contype/conaffinity filter."""
    obj = mujoco.mjtObj
    if model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT):
        return
    if model.npair:
        yield "the model has explicit contact pairs"
    for a, b in np.argwhere(np.triu(terms.collision_filter(model))):
        first = mujoco.mj_id2name(model, obj.mjOBJ_GEOM, a) or f"#{a}"
        second = mujoco.mj_id2name(model, obj.mjOBJ_GEOM, b) or f"#{b}"
        yield f"geoms {first!r} and {second!r} can collide"


def constraint_sources(model: mujoco.MjModel):
    """Each constraint ``model`` has besides contacts (constraints not disabled): joint and
    tendon limits, equality constraints, dry friction."""
    if model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT):
        return
    for j in np.flatnonzero(model.jnt_limited):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"#{j}"
        yield f"joint {name!r} has a range (a limit constraint)"
    if model.neq:
        yield "the model has equality constraints"
    if np.any(model.tendon_limited):
        yield "a tendon has a range (a limit constraint)"
    if np.any(model.dof_frictionloss > 0):
        yield "a joint has dry friction (frictionloss)"


def mjx_problems(mj_model: mujoco.MjModel, backend: str = "jax") -> list[str]:
    """Every feature of ``mj_model`` MJX cannot simulate with ``backend``, each as ``what: fix``:
    for ``"warp"`` the JAX step's list less what ``WARP_SIMULATES`` (MuJoCo Warp's own
    ``put_model`` refuses the rest it lacks)."""
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    warp = backend == "warp"
    return (
        _option_problems(mj_model, mjx, warp)
        + _element_problems(mj_model, mjx, warp)
        + _contact_sensor_problems(mj_model)
        + _collision_problems(mj_model, warp)
    )


def refusal(
    mj_model: mujoco.MjModel, where: str, problems: list[str], backend: str = "jax"
) -> TaskError:
    """The one-line ``TaskError`` for ``problems`` (``mjx_problems`` with ``backend``); for the
    JAX backend it points at the Warp backend where that simulates the model (only features of
    ``WARP_SIMULATES``, and MuJoCo Warp takes it: ``backend.warp_accepts``)."""
    warp_takes = (
        backend == "jax" and not mjx_problems(mj_model, "warp") and backends.warp_accepts(mj_model)
    )
    hint = (
        (
            "; or plan with MJX's Warp backend, which simulates this as C MuJoCo does (backend = "
            '"warp" in the '
            'task file\'s [planner], --backend warp, load_task(..., backend="warp"))'
        )
        if warp_takes
        else ""
    )
    return TaskError(f"{where}: MJX cannot simulate this model: {'; '.join(problems)}{hint}")


# Where the measurements behind backend = "auto" are (one H100, ../shared/gpu-runs/2026-12-23-h100).
_MEASURED = "docs/BENCHMARKS.md, MJX-JAX against MJX-Warp"


def choose_backend(
    mj_model: mujoco.MjModel,
    *,
    randomized: bool = False,
    shard_samples: bool = False,
    contact_terms: bool = False,
) -> tuple[str, str]:
    """(the MJX backend ``backend = "auto"`` picks for planning on ``mj_model`` here, why), by
    the measurements (``_MEASURED``): MJX-Warp on a GPU where contacts or constraints can occur
    (the 6-object push scene 6-15x faster under Warp), MJX-JAX for smooth dynamics (Dubins
    rollouts 5x faster under JAX), on a CPU, and wherever Warp cannot serve the run (no
    warp-lang, float64, model variants, samples split over devices); Warp wherever MJX's JAX
    step cannot simulate the model and Warp can."""
    problems = mjx_problems(mj_model, "jax")
    if problems:
        problem = problems[0].split(":")[0]
        return "warp", f"MJX's JAX step cannot simulate this model ({problem}); MuJoCo Warp can"
    source = next(contact_sources(mj_model), None) or next(constraint_sources(mj_model), None)
    stay = next(_jax_reasons(mj_model, source, randomized, shard_samples, contact_terms), None)
    if stay is not None:
        return "jax", stay
    return "warp", (
        f"{source}: MJX-Warp measured 6-15x faster with contacts (6-object push scene, "
        f"one H100; {_MEASURED})"
    )


def _jax_reasons(
    mj_model, source: str | None, randomized: bool, shard_samples: bool, contact_terms: bool
):
    """Each reason ``choose_backend`` keeps MJX-JAX for a model both backends simulate, in
    order (the first is the one given)."""
    import jax

    platform = jax.devices()[0].platform
    if platform not in ("gpu", "cuda"):
        yield f"on the {platform.upper()} (MJX-Warp is chosen on a GPU, where it was measured)"
        return
    if randomized:
        yield "[randomize] plans over model variants, which only MJX-JAX vmaps"
    if shard_samples:
        yield "shard_samples splits the samples over devices, which only MJX-JAX does"
    if contact_terms:
        yield "[[cost.contact]] reads MJX-JAX's contact arrays"
    if jax.config.jax_enable_x64:
        yield "jax_enable_x64 is on and MJX-Warp steps in float32"
    from mjx_mppi._mjx import import_mjx

    import_mjx()
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        yield "warp-lang is not installed (pip install 'mjx-mppi[warp]' for MJX-Warp)"
        return
    if source is None:
        yield (
            "no contacts or constraints: MJX-JAX measured faster on smooth dynamics (Dubins "
            f"rollouts, N = 1024: 2.59 ms against 12.7 ms under Warp, one H100; {_MEASURED})"
        )
    elif not backends.warp_accepts(mj_model):
        yield f"{source}, but MuJoCo Warp does not take this model"


def model_backend(backend: str | None, where: str) -> str:
    """The MJX backend a task's model is checked for: ``backend`` (``"auto"``: the JAX step's
    rules, or Warp's where only Warp simulates the model), else ``"jax"``."""
    chosen = "jax" if backend is None else backend
    if chosen not in (*BACKENDS, "auto"):
        raise TaskError(f"{where}: backend must be one of {['auto', *BACKENDS]}, got {chosen!r}")
    return chosen


def check_mjx_support(mj_model: mujoco.MjModel, where: str, backend: str = "jax") -> mujoco.MjModel:
    """The model the task uses, checked for the MJX ``backend`` it will be stepped with: one
    ``TaskError`` line naming every feature MJX cannot simulate with it, where it is and its fix
    (``mjx_problems``, ``refusal``). JAX: ``mj_model`` itself, or a copy with ``DIAGNOSTIC_FLAGS``
    cleared (one ``MjxFlagWarning``). Warp: ``mj_model`` unchanged, once MuJoCo Warp's own
    ``put_model`` takes it too (``backend.put_warp_model``: one line naming what Warp lacks, or a
    missing warp-lang)."""
    if backend == "auto":
        warp_only = (
            mjx_problems(mj_model, "jax")
            and not mjx_problems(mj_model, "warp")
            and backends.warp_accepts(mj_model)
        )
        backend = "warp" if warp_only else "jax"
    problems = mjx_problems(mj_model, backend)
    if problems:
        raise refusal(mj_model, where, problems, backend)
    if backend == "warp":
        backends.put_warp_model(mj_model, None, where)
        return mj_model
    cleared = [bit for bit in _enable_bits(mj_model.opt.enableflags) if bit in DIAGNOSTIC_FLAGS]
    if not cleared:
        return mj_model
    model = copy.deepcopy(mj_model)
    for bit in cleared:
        model.opt.enableflags &= ~int(bit)
    flags = ", ".join(f'<flag {_flag(bit)}="enable"/>' for bit in cleared)
    warnings.warn(
        f"{where}: {flags} cleared: MJX cannot compute it and it changes no trajectory "
        "(remove it from the MJCF to silence this)",
        MjxFlagWarning,
        stacklevel=2,
    )
    return model


# C MuJoCo's warnings that it has given up on the state: it zeroes a huge control (BADCTRL) or
# resets the whole state to the model's qpos0 (BADQPOS, BADQVEL, BADQACC) and carries on.
DIVERGENCE = {
    mujoco.mjtWarning.mjWARN_BADCTRL: "a control was NaN or above 1e10 and C MuJoCo zeroed it "
    "(mjWARN_BADCTRL)",
    mujoco.mjtWarning.mjWARN_BADQPOS: "a position became NaN or huge and C MuJoCo reset the state "
    "to qpos0 (mjWARN_BADQPOS)",
    mujoco.mjtWarning.mjWARN_BADQVEL: "a velocity became NaN or huge and C MuJoCo reset the state "
    "to qpos0 (mjWARN_BADQVEL)",
    mujoco.mjtWarning.mjWARN_BADQACC: (
        "the acceleration became NaN or huge (the simulation is unstable) and C MuJoCo "
        "reset the state to qpos0 (mjWARN_BADQACC)"
    ),
}


@contextlib.contextmanager
def quiet_mujoco_warnings():
    """Within the block C MuJoCo's warnings are collected in the yielded list instead of being
    printed on stderr and appended to MUJOCO_LOG.TXT in the working directory (its default);
    the divergence they report is read from the data's counters (``step_or_divergence``)."""
    previous = mujoco.get_mju_user_warning()
    messages: list[str] = []
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)


def step_or_divergence(m: mujoco.MjModel, data: mujoco.MjData, nstep: int = 1) -> str | None:
    """``mj_step`` ``nstep`` times; what went wrong if C MuJoCo gave up on the state in them
    (``DIVERGENCE``: a reset clears the counters and counts itself, so one is seen whenever it
    happened; a non-finite state too), else None. Call inside ``quiet_mujoco_warnings``."""
    for warning in DIVERGENCE:
        data.warning[int(warning)].number = 0
    mujoco.mj_step(m, data, nstep=nstep)
    for warning, what in DIVERGENCE.items():
        if data.warning[int(warning)].number:
            return what
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
        return "the state became non-finite"
    return None


NOMINAL_CHECK_STEPS = (
    1000  # the simulation steps check_nominal takes at most (a divergence shows early)
)


def check_nominal(
    m: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray, where: str, fix: str
) -> None:
    """Step C MuJoCo from (qpos (nq,), qvel (nv,)) under the full controls ``ctrl`` (S, nu), one
    row a step (the first ``NOMINAL_CHECK_STEPS``), and refuse (``TaskError`` ending in ``fix``)
    a model that diverges there: a model no rollout around the nominal can simulate (a fixed
    control too large, a timestep too long for its gains)."""
    data = mujoco.MjData(m)
    data.qpos[:], data.qvel[:] = qpos, qvel
    with quiet_mujoco_warnings():
        for step, row in enumerate(ctrl[:NOMINAL_CHECK_STEPS]):
            data.ctrl[:] = row
            problem = step_or_divergence(m, data)
            if problem is not None:
                raise TaskError(
                    f"{where}: the model diverges from the start under the nominal controls at "
                    "step "
                    f"{step + 1}: {problem}; {fix}"
                )


def put_model(mj_model: mujoco.MjModel, where: str):
    """``mjx.put_model(mj_model)`` for the JAX backend: the rules above first (a task loaded
    for the Warp backend was not checked against them), and any ``NotImplementedError`` they
    missed turned into a one-line ``TaskError`` naming the model."""
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()

    problems = mjx_problems(mj_model)
    if problems:
        raise refusal(mj_model, where, problems)
    try:
        return mjx.put_model(mj_model)
    except NotImplementedError as exc:
        raise TaskError(
            f"{where}: MJX cannot simulate this model: {' '.join(str(exc).split())}"
        ) from None
