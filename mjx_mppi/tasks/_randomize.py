"""Domain randomisation: R variants of a task's model, and the risk measures over them.

A task's ``[randomize]`` section (``make_task(randomize=...)``, the same keys as a dict) says
what varies: body masses (a scale of mass and inertia), the sliding friction of geoms, geom
sizes (a scale) and the positions of static geoms, obstacles included (a world-frame shift).
``parse`` checks it on the host, before anything compiles, into a ``Randomization``.
``variant_models`` draws R host models from its seed (numpy's ``default_rng``: the same seed
gives the same variants); ``batch_model`` stacks the randomised fields of those models on a
leading axis of one ``mjx.Model``, with the ``in_axes`` tree that maps only those fields, so the
rollout vmaps over the variants in one compiled program (``mjx_mppi.sim._rollout``), whatever R;
``geometry`` gives the closed-form obstacle distances (``mjx_mppi.tasks._distance``) the same sizes
and
shifts, so an obstacle moves in the MJX scene and in the feasibility test alike.

Robust planning (``mjx_mppi.sim._rollout``): every sample is rolled out in every variant; its cost
is a risk measure of its R costs (``risk``) and it is feasible only if it is feasible in every
variant (hard constraints, eq. weight_sample, over the whole set of variants).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import mujoco
import numpy as np

from mjx_mppi import _validate as validate
from mjx_mppi._errors import TaskError

RISKS = ("mean", "worst", "cvar", "entropic")
# What each kind of entry randomises: the object it names and what its [lower, upper] means.
KINDS = {
    "mass": ("body", "a scale of the body's mass and inertia, > 0"),
    "friction": ("geom", "the geom's sliding friction coefficient, >= 0"),
    "size": ("geom", "a scale of the geom's size (every component), > 0"),
    "position": ("geom", "a world-frame shift [x, y, z] of a static geom, in metres"),
}
# The mjx.Model fields each kind changes: its own, and those C MuJoCo derives from them
# (``mj_setConst`` after a mass change, down to the cameras' and lights' offsets from the
# subtree centre of mass; the bounding sphere and box of a resized geom). Checked field by
# field against ``mjx.put_model`` of the host variant (tests/test_randomize.py).
FIELDS = {
    "mass": (
        "body_mass",
        "body_inertia",
        "body_subtreemass",
        "body_invweight0",
        "dof_invweight0",
        "tendon_invweight0",
        "actuator_acc0",
        "dof_M0",
        "cam_poscom0",
        "light_poscom0",
    ),
    "friction": ("geom_friction",),
    "size": ("geom_size", "geom_rbound", "geom_aabb"),
    "position": ("geom_pos",),
}
_SECTION_KEYS = ("variants", "seed", "risk", "alpha", "beta", *KINDS)
_OBJECT = {"body": mujoco.mjtObj.mjOBJ_BODY, "geom": mujoco.mjtObj.mjOBJ_GEOM}


class Entry(NamedTuple):
    """One ``[[randomize.<kind>]]`` entry: ``ids`` the bodies (mass) or geoms it names, each
    drawn independently and uniformly from ``[lower, upper]`` (() arrays; (3,) for position)."""

    kind: str
    ids: tuple[int, ...]
    lower: np.ndarray
    upper: np.ndarray


class Randomization(NamedTuple):
    """A validated ``[randomize]`` section: R = ``variants`` models drawn from ``seed``, the
    ``risk`` measure over them (``alpha``: the CVaR level, ``beta``: the entropic risk
    aversion, NaN where the measure has none) and the ``entries``."""

    variants: int
    seed: int
    risk: str
    alpha: float
    beta: float
    entries: tuple[Entry, ...]

    def describe(self) -> str:
        """One line, e.g. ``8 variants (seed 0), risk cvar (alpha = 0.25): position of 10
        geoms``."""
        parameter = {
            "cvar": f" (alpha = {self.alpha:g})",
            "entropic": f" (beta = {self.beta:g})",
        }.get(self.risk, "")
        what = ", ".join(
            f"{e.kind} of {len(e.ids)} {KINDS[e.kind][0]}{'s' * (len(e.ids) != 1)}"
            for e in self.entries
        )
        return f"{self.variants} variants (seed {self.seed}), risk {self.risk}{parameter}: {what}"


class Variants(NamedTuple):
    """R drawn variants: ``models`` the host ``mujoco.MjModel`` copies (C MuJoCo plants),
    ``geom_size (R, ngeom, 3)`` and ``geom_shift (R, ngeom, 3)`` (the world-frame shift of each
    geom, zero where not moved) for the closed-form distances, ``draws`` per entry the values
    drawn, (R, len(ids)) or (R, len(ids), 3) for position."""

    models: tuple
    geom_size: np.ndarray
    geom_shift: np.ndarray
    draws: tuple


class GeomVariant(NamedTuple):
    """Per-variant geometry for ``mjx_mppi.tasks._distance``: ``size (ngeom, 3)``, ``shift (ngeom,
    3)``
    (a leading R axis where batched)."""

    size: Any
    shift: Any


def parse(
    mj_model: mujoco.MjModel, raw: Mapping[str, Any] | None, where: str
) -> Randomization | None:
    """The ``[randomize]`` section (or ``make_task``'s ``randomize`` dict) checked against the
    model: ``TaskError`` naming ``randomize.<key>`` and the fix. None stays None (no variants)."""
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise TaskError(f"{where}: [randomize] must be a table, got {raw!r}")
    validate.known_keys(raw, _SECTION_KEYS, where, "[randomize]")
    entries = tuple(
        entry for kind in KINDS for entry in _entries(mj_model, kind, raw.get(kind, []), where)
    )
    if not entries:
        raise TaskError(
            f"{where}: [randomize] randomises nothing; add a [[randomize.mass]], "
            "[[randomize.friction]], "
            "[[randomize.size]] or [[randomize.position]] entry, or remove [randomize]"
        )
    return Randomization(**settings(raw, where), entries=entries)


def settings(raw: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``variants``, ``seed``, ``risk``, ``alpha``, ``beta`` of a ``[randomize]`` mapping, checked:
    R >= 1, seed >= 0, alpha in (0, 1] for ``cvar`` only, beta > 0 for ``entropic`` only."""
    variants = validate.integer(
        f"{where}: randomize.variants", raw.get("variants", 8), 1, TaskError
    )
    seed = validate.integer(f"{where}: randomize.seed", raw.get("seed", 0), 0, TaskError)
    risk = validate.one_of(f"{where}: randomize.risk", raw.get("risk", "mean"), RISKS, TaskError)
    values = {"alpha": math.nan, "beta": math.nan}
    for key, owner, meaning in (
        ("alpha", "cvar", "the fraction of worst variants CVaR averages, in (0, 1]"),
        ("beta", "entropic", "the risk aversion of the entropic risk, > 0, in 1 / cost units"),
    ):
        if (key in raw) != (risk == owner):
            fix = (
                f"add {key} ({meaning})"
                if risk == owner
                else f"remove {key} or set risk = {owner!r}"
            )
            raise TaskError(
                f"{where}: randomize.{key} goes with risk = {owner!r} only, got risk = {risk!r}; "
                f"{fix}"
            )
        if key in raw:
            values[key] = validate.finite(
                f"{where}: randomize.{key}", raw[key], positive=True, error=TaskError
            )
    if risk == "cvar" and values["alpha"] > 1:
        raise TaskError(
            f"{where}: randomize.alpha must lie in (0, 1] (the fraction of worst variants CVaR "
            "averages; "
            f"1 is the mean), got {values['alpha']!r}"
        )
    return dict(variants=variants, seed=seed, risk=risk, **values)


def _entries(mj_model: mujoco.MjModel, kind: str, raw: Any, where: str) -> list[Entry]:
    """The ``[[randomize.<kind>]]`` entries, each naming objects that exist, once per kind."""
    target, meaning = KINDS[kind]
    field = f"{where}: randomize.{kind}"
    if isinstance(raw, Mapping):
        raw = [raw]
    if not isinstance(raw, (list, tuple)) or not all(isinstance(e, Mapping) for e in raw):
        raise TaskError(f"{field} must be a list of tables ([[randomize.{kind}]]), got {raw!r}")
    entries, seen = [], {}
    for i, entry in enumerate(raw):
        label = f"{field}[{i}]"
        validate.known_keys(entry, {target, "prefix", "lower", "upper"}, label)
        ids = _select(mj_model, target, entry, label)
        for i_obj in ids:
            if i_obj in seen:
                raise TaskError(
                    f"{label}: {target} {_name(mj_model, target, i_obj)} is already randomised by "
                    f"{seen[i_obj]}; name each {target} once per kind"
                )
            seen[i_obj] = label
            if kind == "position":
                _check_static(mj_model, i_obj, label)
        lower, upper = _range(entry, kind, label, meaning)
        entries.append(Entry(kind, ids, lower, upper))
    return entries


def _select(
    mj_model: mujoco.MjModel, target: str, entry: Mapping[str, Any], label: str
) -> tuple[int, ...]:
    """The ids an entry names: its ``body``/``geom`` name or every name starting with ``prefix``."""
    if (target in entry) == ("prefix" in entry):
        raise TaskError(f'{label}: give either {target} = "name" or prefix = "..." (exactly one)')
    count = mj_model.nbody if target == "body" else mj_model.ngeom
    names = [mujoco.mj_id2name(mj_model, _OBJECT[target], i) or "" for i in range(count)]
    value = entry.get(target, entry.get("prefix"))
    if not isinstance(value, str) or not value:
        raise TaskError(
            f"{label}: {target if target in entry else 'prefix'} must be a non-empty string, got "
            f"{value!r}"
        )
    ids = [
        i for i, n in enumerate(names) if (n == value if target in entry else n.startswith(value))
    ]
    if not ids:
        close = difflib.get_close_matches(value, [n for n in names if n], n=3)
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        what = (
            f"no {target} named {value!r}"
            if target in entry
            else f"no {target} name starts with {value!r}"
        )
        raise TaskError(
            f"{label}: {what} in the model{hint}; use the name of a <{target}> in the MJCF"
        )
    return tuple(ids)


def _range(
    entry: Mapping[str, Any], kind: str, label: str, meaning: str
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of an entry: finite, of the kind's shape, lower <= upper, in its domain."""
    shape = (3,) if kind == "position" else ()
    bounds = []
    for key in ("lower", "upper"):
        array = validate.real_array(entry.get(key))
        if array is None or array.shape != shape or not np.isfinite(array).all():
            want = "a list of 3 finite numbers" if shape else "a finite number"
            raise TaskError(f"{label}: {key} must be {want} ({meaning}), got {entry.get(key)!r}")
        bounds.append(array)
    lower, upper = bounds
    if (lower > upper).any():
        raise TaskError(
            f"{label}: the range is reversed, lower {lower.tolist()} > upper {upper.tolist()}; "
            "swap lower and upper"
        )
    if (kind in ("mass", "size") and lower <= 0) or (kind == "friction" and lower < 0):
        raise TaskError(
            f"{label}: lower must be {meaning.rsplit(', ', 1)[1]} ({meaning}), got {lower.tolist()}"
        )
    return lower, upper


def _check_static(mj_model: mujoco.MjModel, geom: int, label: str) -> None:
    """``TaskError`` unless the geom's body is welded to the world (and not a mocap body)."""
    body = int(mj_model.geom_bodyid[geom])
    if mj_model.body_weldid[body] != 0 or mj_model.body_mocapid[body] >= 0:
        raise TaskError(
            f"{label}: geom {_name(mj_model, 'geom', geom)} moves with body "
            f"{_name(mj_model, 'body', body)}; only geoms of static bodies (welded to the world, "
            "not mocap) "
            "can be shifted: randomise a moving object through its start state instead"
        )


def _name(mj_model: mujoco.MjModel, target: str, i: int) -> str:
    """An object's quoted name, or ``#id`` when unnamed."""
    name = mujoco.mj_id2name(mj_model, _OBJECT[target], i)
    return repr(name) if name else f"#{i}"


def respecify(task, **changes):
    """``task`` (a ``Task``) with its randomisation's settings changed (``variants``, ``seed``,
    ``risk``, ``alpha``, ``beta``; checked as in a task file), e.g. more variants or held-out
    ones drawn from another seed; ``task.randomization`` must not be None."""
    spec = task.randomization
    if spec is None:
        raise TaskError(f"{task.source}: the task has no [randomize] section to change; add one")
    risk = changes.get("risk", spec.risk)
    current = {k: getattr(spec, k) for k in ("variants", "seed", "risk")}
    current.update(
        {
            k: getattr(spec, k)
            for k, owner in (("alpha", "cvar"), ("beta", "entropic"))
            if risk == owner and not math.isnan(getattr(spec, k))
        }
    )
    return dataclasses.replace(
        task, randomization=spec._replace(**settings({**current, **changes}, task.source))
    )


def draw(
    spec: Randomization, *, seed: int | None = None, variants: int | None = None
) -> tuple[np.ndarray, ...]:
    """The values of every entry for R variants (default ``spec.variants``) from ``seed`` (default
    ``spec.seed``): (R, len(ids)) per entry, (R, len(ids), 3) for position; entries in order."""
    rng = np.random.default_rng(spec.seed if seed is None else seed)
    count = spec.variants if variants is None else variants
    return tuple(
        rng.uniform(e.lower, e.upper, size=(count, len(e.ids), *e.lower.shape))
        for e in spec.entries
    )


def variant_models(
    mj_model: mujoco.MjModel,
    spec: Randomization,
    *,
    seed: int | None = None,
    variants: int | None = None,
) -> Variants:
    """R host copies of ``mj_model`` with the values ``draw`` gives. After a mass change the
    constants C MuJoCo derives from masses are recomputed (``mj_setConst``); with sizes or
    positions randomised C MuJoCo's midphase is switched off in the copies (its bounding-volume
    tree of a body's geoms is built at compile and would miss a moved or grown geom; the flag
    only culls pairs, so the contacts found are unchanged)."""
    draws = draw(spec, seed=seed, variants=variants)
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    count = len(draws[0])
    shift = np.zeros((count, mj_model.ngeom, 3))
    models = []
    for r in range(count):
        model = copy.deepcopy(mj_model)
        for entry, values in zip(spec.entries, draws):
            ids = np.asarray(entry.ids)
            if entry.kind == "mass":
                model.body_mass[ids] *= values[r]
                model.body_inertia[ids] *= values[r][:, None]
            elif entry.kind == "friction":
                model.geom_friction[ids, 0] = values[r]
            elif entry.kind == "size":
                model.geom_size[ids] *= values[r][:, None]
                model.geom_rbound[ids] *= values[r]
                model.geom_aabb[ids] *= values[r][:, None]
            else:  # a world-frame shift: geom_pos is in the frame of the geom's (static) body
                rotation = data.xmat[mj_model.geom_bodyid[ids]].reshape(-1, 3, 3)
                model.geom_pos[ids] += np.einsum("gji,gj->gi", rotation, values[r])
                shift[r, ids] = values[r]
        kinds = {e.kind for e in spec.entries}
        if "mass" in kinds:
            mujoco.mj_setConst(model, mujoco.MjData(model))
        if kinds & {"size", "position"}:
            model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
        models.append(model)
    return Variants(tuple(models), np.stack([m.geom_size for m in models]), shift, draws)


def batched_fields(spec: Randomization) -> tuple[str, ...]:
    """The ``mjx.Model`` fields that vary over the variants of ``spec``, sorted."""
    return tuple(sorted({f for e in spec.entries for f in FIELDS[e.kind]}))


def batch_model(model, variants: Variants, spec: Randomization):
    """(the MJX ``model`` with each of ``batched_fields`` replaced by its R values stacked on a
    leading axis, the matching ``in_axes`` tree: 0 on those fields, None elsewhere). The values
    come from the host ``variants``, cast to the dtype of ``model``'s own field."""
    import jax
    import jax.numpy as jnp

    fields = batched_fields(spec)
    values = {}
    for f in fields:
        nominal = getattr(model, f)
        stacked = np.stack([np.asarray(getattr(m, f)) for m in variants.models])
        values[f] = jnp.asarray(
            stacked.reshape(len(variants.models), *nominal.shape), nominal.dtype
        )
    axes = jax.tree.map(lambda _: None, model).replace(**{f: 0 for f in fields})
    return model.replace(**values), axes


def geometry(variants: Variants, dtype) -> GeomVariant:
    """The (R, ngeom, 3) sizes and world-frame shifts of ``variants`` as JAX arrays of ``dtype``."""
    import jax.numpy as jnp

    return GeomVariant(
        jnp.asarray(variants.geom_size, dtype), jnp.asarray(variants.geom_shift, dtype)
    )


def risk(costs, spec: Randomization):
    """The risk measure of per-variant costs ``(..., R)`` -> ``(...)``, over the R variants as
    equally likely outcomes; +inf where any cost is not finite (such a sample is infeasible).

    - ``mean``: ``(1/R) sum_r c_r``;  ``worst``: ``max_r c_r``;
    - ``cvar`` (Rockafellar-Uryasev): ``min_z z + (1/(alpha R)) sum_r (c_r - z)_+``, the mean of
      the worst ``alpha R`` costs, the boundary one weighted by its fraction (``alpha = 1``:
      the mean; ``alpha R <= 1``: the worst);
    - ``entropic``: ``(1/beta) log((1/R) sum_r exp(beta c_r))``, between the mean
      (``beta -> 0``) and the worst (``beta -> inf``).
    """
    import jax.numpy as jnp
    from jax.scipy.special import logsumexp

    finite = jnp.isfinite(costs).all(axis=-1)
    c = jnp.where(jnp.isfinite(costs), costs, 0.0)
    count = c.shape[-1]
    if spec.risk == "mean":
        value = jnp.mean(c, axis=-1)
    elif spec.risk == "worst":
        value = jnp.max(c, axis=-1)
    elif spec.risk == "cvar":
        level = spec.alpha * count
        weights = jnp.clip(level - jnp.arange(count, dtype=c.dtype), 0.0, 1.0) / level  # sums to 1
        value = jnp.sum(jnp.sort(c, axis=-1)[..., ::-1] * weights, axis=-1)
    else:
        value = (logsumexp(spec.beta * c, axis=-1) - math.log(count)) / spec.beta
    return jnp.where(finite, value, jnp.inf)
