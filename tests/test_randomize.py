"""Robust planning over domain-randomised model variants (mjx_mppi.tasks._randomize, the rollout's
side).

Known answers: the double integrator with mass m steps x_{t+1} = A x_t + B u_t / m, so each
variant's cost is the paper's recursion with its drawn mass; the risk measures against numpy
references written from their definitions (CVaR as Rockafellar-Uryasev's minimum over z);
obstacle shifts against C MuJoCo's mj_geomDistance in the host variant; every field of the
batched mjx.Model against mjx.put_model of the host variant; R = 1 with zero-width ranges
against the nominal planner, bit for bit.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_mppi import (
    HyperparameterError,
    Planner,
    TaskError,
    load_settings,
    load_task,
    make_task,
)
from mjx_mppi.cli._main import main
from mjx_mppi.core import _free_energy as fe
from mjx_mppi.sim import make_rollout
from mjx_mppi.sim._rollout import make_single_rollout, variant_batch
from mjx_mppi.tasks import _randomize as randomize
from mjx_mppi.tasks import models_dir
from mjx_mppi.tasks._collision import host_clearance

A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([0.5, 1.0])
DI = (models_dir() / "double_integrator.toml").read_text()
DI_RANDOM = (
    DI
    + """
[randomize]
variants = 4
seed = 7
risk = "mean"
[[randomize.mass]]
body = "mass"
lower = 0.5
upper = 2.0
"""
)


def task_file(tmp_path, text, name="task.toml"):
    (tmp_path / "double_integrator.xml").write_text(
        (models_dir() / "double_integrator.xml").read_text()
    )
    path = tmp_path / name
    path.write_text(text)
    return path


def spec_of(**raw):
    return randomize.parse(
        load_task("double_integrator").mj_model,
        {"mass": [dict(body="mass", lower=1, upper=2)], **raw},
        "t",
    )


# -- risk measures -------------------------------------------------------------------------


def cvar_reference(c, alpha):
    """Rockafellar-Uryasev: min over z of z + E[(c - z)_+] / alpha; the minimum is at an atom."""
    return min(z + np.mean(np.maximum(c - z, 0.0)) / alpha for z in c)


@pytest.mark.parametrize("count", [1, 4, 7])
def test_risk_measures_match_numpy_references(count):
    costs = np.random.default_rng(count).uniform(0.0, 50.0, (6, count))
    got = {}
    for risk, extra in (
        ("mean", {}),
        ("worst", {}),
        ("entropic", {"beta": 0.1}),
        *(("cvar", {"alpha": a}) for a in (0.1, 0.25, 0.5, 0.9, 1.0)),
    ):
        spec = spec_of(risk=risk, **extra)
        value = np.asarray(randomize.risk(jnp.asarray(costs, jnp.float32), spec), np.float64)
        if risk == "mean":
            expected = costs.mean(axis=1)
        elif risk == "worst":
            expected = costs.max(axis=1)
        elif risk == "entropic":
            expected = np.log(np.mean(np.exp(0.1 * costs), axis=1)) / 0.1
        else:
            expected = np.array([cvar_reference(c, extra["alpha"]) for c in costs])
        np.testing.assert_allclose(value, expected, rtol=2e-6, err_msg=f"{risk} {extra}")
        got[(risk, extra.get("alpha"))] = value
    np.testing.assert_allclose(
        got[("cvar", 1.0)], got[("mean", None)], rtol=1e-6
    )  # alpha = 1: the mean
    if count > 1:  # alpha R <= 1: the worst case; in between, between the two
        np.testing.assert_allclose(got[("cvar", 0.1)], got[("worst", None)], rtol=1e-6)
        assert np.all(got[("mean", None)] < got[("cvar", 0.5)]) and np.all(
            got[("cvar", 0.5)] < got[("worst", None)]
        )


def test_risk_of_a_non_finite_variant_cost_is_inf():
    costs = jnp.array([[1.0, jnp.inf, 2.0], [1.0, 2.0, 3.0], [jnp.nan, 0.0, 0.0]])
    for risk, extra in (
        ("mean", {}),
        ("worst", {}),
        ("cvar", {"alpha": 0.5}),
        ("entropic", {"beta": 1.0}),
    ):
        value = np.asarray(randomize.risk(costs, spec_of(risk=risk, **extra)))
        assert np.isinf(value[0]) and np.isfinite(value[1]) and np.isinf(value[2]), risk


# -- bad input -----------------------------------------------------------------------------

BAD = [
    ("no variants", "variants = 4", "variants = 0", "randomize.variants must be an integer >= 1"),
    (
        "unknown body",
        'body = "mass"\nlower',
        'body = "mas"\nlower',
        "no body named 'mas' in the model (did you mean 'mass'?)",
    ),
    (
        "reversed range",
        "lower = 0.5\nupper = 2.0",
        "lower = 2.0\nupper = 0.5",
        "the range is reversed",
    ),
    ("mass scale not positive", "lower = 0.5", "lower = 0.0", "lower must be > 0"),
    (
        "alpha above one",
        'risk = "mean"',
        'risk = "cvar"\nalpha = 1.5',
        "randomize.alpha must lie in (0, 1]",
    ),
    (
        "alpha zero",
        'risk = "mean"',
        'risk = "cvar"\nalpha = 0.0',
        "randomize.alpha must be a finite number > 0",
    ),
    ("cvar without alpha", 'risk = "mean"', 'risk = "cvar"', "add alpha"),
    (
        "alpha without cvar",
        'risk = "mean"',
        'risk = "mean"\nalpha = 0.5',
        "remove alpha or set risk = 'cvar'",
    ),
    ("entropic without beta", 'risk = "mean"', 'risk = "entropic"', "add beta"),
    ("unknown risk", 'risk = "mean"', 'risk = "median"', "randomize.risk must be one of"),
    ("unknown key", "seed = 7", "seed = 7\nsamples = 3", "unknown key 'samples' in [randomize]"),
    (
        "unknown entry key",
        'body = "mass"\nlower',
        'body = "mass"\nscale = 2\nlower',
        "unknown key 'scale'",
    ),
    (
        "unknown geom",
        "[[randomize.mass]]",
        '[[randomize.size]]\ngeom = "bal"\nlower = 1\nupper = 1\n[[randomize.mass]]',
        "randomize.size[0]: no geom named 'bal'",
    ),
    (
        "moving geom shifted",
        "[[randomize.mass]]",
        '[[randomize.position]]\ngeom = "block"\nlower = [0, 0, 0]\nupper = [0, 0, '
        "0]\n[[randomize.mass]]",
        "geom 'block' moves with body 'mass'",
    ),
    (
        "position not a vector",
        "[[randomize.mass]]",
        '[[randomize.position]]\ngeom = "rail"\nlower = 0\nupper = 0\n[[randomize.mass]]',
        "lower must be a list of 3 finite numbers",
    ),
]


@pytest.mark.parametrize("name, old, new, expected", BAD, ids=[c[0] for c in BAD])
def test_bad_randomize_input_is_one_line_before_compiling(
    name, old, new, expected, tmp_path, capsys, compile_counter
):
    assert DI_RANDOM.count(old) == 1
    path = task_file(tmp_path, DI_RANDOM.replace(old, new, 1))
    with pytest.raises(TaskError) as info:
        load_task(path)
    message = str(info.value)
    assert expected in message and str(path) in message and "\n" not in message
    assert main(["plan", str(path), "--json", str(tmp_path / "out.json"), "--quiet"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0]
    assert not compile_counter


def test_python_api_checks_the_same_and_warp_is_refused(compile_counter):
    xml = models_dir() / "double_integrator.xml"
    with pytest.raises(TaskError, match="randomize.mass\\[0\\]: the range is reversed"):
        make_task(xml, horizon=3, randomize={"mass": [dict(body="mass", lower=2.0, upper=1.0)]})
    with pytest.raises(TaskError, match="randomises nothing"):
        make_task(xml, horizon=3, randomize={"variants": 2})
    task = make_task(xml, horizon=3, randomize={"mass": [dict(body="mass", lower=1.0, upper=2.0)]})
    with pytest.raises(HyperparameterError, match='needs backend = "jax"'):
        make_rollout(task, "warp")
    with pytest.raises(TaskError, match="randomize.variants must be an integer >= 1"):
        randomize.respecify(task, variants=0)
    assert randomize.respecify(task, variants=3, seed=5).randomization.variants == 3
    assert not compile_counter


# -- the variants --------------------------------------------------------------------------

PUSHER_RANDOM = {
    "variants": 3,
    "seed": 11,
    "mass": [dict(body="object", lower=0.5, upper=2.0)],
    "friction": [dict(geom="object", lower=0.2, upper=1.0)],
    "size": [dict(geom="post", lower=0.8, upper=1.2)],
    "position": [dict(geom="post", lower=[-0.02, -0.02, 0.0], upper=[0.02, 0.02, 0.0])],
}


def test_variants_are_drawn_from_the_seed_and_every_mjx_field_matches_put_model():
    """The batched model's variant r equals mjx.put_model of host variant r in every array field
    (the drawn fields and what C MuJoCo derives from them); the rest is the nominal model's."""
    from mujoco import mjx

    nominal = load_task("pusher")
    spec = randomize.parse(nominal.mj_model, PUSHER_RANDOM, "pusher")
    task = dataclasses.replace(nominal, randomization=spec)
    host = randomize.variant_models(task.mj_model, spec)
    again = randomize.variant_models(task.mj_model, spec)
    other = randomize.variant_models(task.mj_model, spec, seed=12)
    for a, b, c in zip(host.draws, again.draws, other.draws):
        np.testing.assert_array_equal(a, b)
        assert not np.allclose(a, c)
    masses, frictions, scales, shifts = host.draws
    body = mujoco.mj_name2id(task.mj_model, mujoco.mjtObj.mjOBJ_BODY, "object")
    post = mujoco.mj_name2id(task.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "post")
    assert len(set(masses[:, 0])) == 3 and np.all((masses > 0.5) & (masses < 2.0))
    for r, model in enumerate(host.models):
        assert model.body_mass[body] == pytest.approx(task.mj_model.body_mass[body] * masses[r, 0])
        assert model.geom_size[post, 0] == pytest.approx(
            task.mj_model.geom_size[post, 0] * scales[r, 0]
        )
        np.testing.assert_allclose(
            model.geom_pos[post], task.mj_model.geom_pos[post] + shifts[r, 0]
        )
        np.testing.assert_allclose(host.geom_shift[r, post], shifts[r, 0])
    xml = (models_dir() / "pusher.xml").read_text()
    for r, model in enumerate(host.models):  # the derived constants: as if the MJCF said that mass
        recompiled = mujoco.MjModel.from_xml_string(
            xml.replace('mass="0.2"', f'mass="{float(0.2 * masses[r, 0])!r}"')
        )
        for name in randomize.FIELDS["mass"]:
            np.testing.assert_allclose(
                getattr(model, name), getattr(recompiled, name), rtol=1e-9, atol=1e-12, err_msg=name
            )
    batched, axes = randomize.batch_model(task.mjx_model, host, spec)
    fields = set(randomize.batched_fields(spec))
    assert jax.tree.leaves(axes) == [0] * len(
        fields
    )  # in_axes: 0 on the drawn fields, None (no leaf) elsewhere
    for r, model in enumerate(host.models):
        reference = mjx.put_model(model)
        for f in dataclasses.fields(reference):
            value = getattr(reference, f.name)
            if isinstance(value, jax.Array):
                got = getattr(batched, f.name)[r] if f.name in fields else getattr(batched, f.name)
                np.testing.assert_array_equal(np.asarray(got), np.asarray(value), err_msg=f.name)


def test_a_shifted_static_geom_is_found_by_c_mujoco_in_its_variant():
    """The host variant moves the geom for C MuJoCo's contacts too (its midphase, built at
    compile, would miss it: the variant turns it off)."""
    xml = """<mujoco><worldbody>
      <geom name="wall" type="box" pos="-1 0 0.1" size="0.05 0.05 0.1"/>
      <geom name="post" type="capsule" fromto="0 0 0 0 0 0.15" size="0.025"/>
      <body name="ball" pos="2 0 0.1"><freejoint/><geom type="sphere" size="0.04"/></body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    spec = randomize.parse(
        model,
        {"variants": 1, "position": [dict(geom="post", lower=[2, 0, 0], upper=[2, 0, 0])]},
        "x",
    )
    variant = randomize.variant_models(model, spec).models[0]
    data = mujoco.MjData(variant)
    mujoco.mj_forward(variant, data)
    assert data.ncon == 1 and {data.contact[0].geom1, data.contact[0].geom2} == {1, 2}


# -- rollouts over the variants ------------------------------------------------------------


@pytest.fixture(scope="module")
def di_random(tmp_path_factory):
    return load_task(task_file(tmp_path_factory.mktemp("di"), DI_RANDOM))


def test_each_variant_follows_the_recursion_with_its_mass_and_feasibility_is_the_and(di_random):
    masses = randomize.draw(di_random.randomization)[0][:, 0]
    controls = np.random.default_rng(0).uniform(-1.0, 1.0, (24, 10, 1))
    out = make_rollout(di_random)(controls)
    expected_cost, expected_feasible = np.zeros((24, 4)), np.zeros((24, 4), bool)
    for j in range(24):
        for r, mass in enumerate(masses):
            x, cost, ok = np.array([2.5, 0.0]), 0.0, True
            for u in controls[j, :, 0]:
                x = A @ x + B * u / mass
                cost += x @ x + u * u
                ok &= -1.0 <= x[1] <= 1.0 and -5.0 <= x[0] <= 5.0
            expected_cost[j, r], expected_feasible[j, r] = cost, ok
    np.testing.assert_allclose(np.asarray(out.variant_cost), expected_cost, rtol=2e-5)
    np.testing.assert_array_equal(np.asarray(out.variant_feasible), expected_feasible)
    np.testing.assert_allclose(np.asarray(out.cost), expected_cost.mean(axis=1), rtol=2e-5)
    np.testing.assert_array_equal(np.asarray(out.feasible), expected_feasible.all(axis=1))
    some = expected_feasible.any(axis=1) & ~expected_feasible.all(axis=1)
    assert some.sum() >= 3, "the controls must include samples feasible in some variants only"
    weights = np.asarray(fe.normalized_weights(fe.log_weights(out.cost, out.feasible, 1.0)))
    assert np.all(weights[~expected_feasible.all(axis=1)] == 0.0) and np.all(
        weights[expected_feasible.all(axis=1)] > 0
    )


def test_shifted_obstacles_move_the_mjx_geometry_and_the_closed_form_distances():
    """Dubins car, pillars shifted and resized per variant: each variant's rollout distance is
    C MuJoCo's mj_geomDistance in the host variant at the rolled-out states, and MJX poses the
    pillars where the host variant has them."""
    from mujoco import mjx

    nominal = load_task("dubins_car")
    spec = randomize.parse(
        nominal.mj_model,
        {
            "variants": 3,
            "seed": 1,
            "position": [dict(prefix="pillar_", lower=[-0.3, -0.3, 0], upper=[0.3, 0.3, 0])],
            "size": [dict(prefix="pillar_", lower=0.8, upper=1.2)],
        },
        "dubins",
    )
    task = dataclasses.replace(nominal, randomization=spec)
    host = randomize.variant_models(task.mj_model, spec)
    (model, geom), _ = variant_batch(task)
    single = jax.jit(make_single_rollout(task))
    controls = jnp.asarray(np.random.default_rng(2).uniform(-3, 3, (20, 1)), jnp.float32)
    distances = []
    for r, host_model in enumerate(host.models):
        variant = (
            model.replace(**{f: getattr(model, f)[r] for f in randomize.batched_fields(spec)}),
            randomize.GeomVariant(geom.size[r], geom.shift[r]),
        )
        out = single(
            controls,
            jnp.asarray(task.qpos0, jnp.float32),
            jnp.asarray(task.qvel0, jnp.float32),
            task.params,
            variant,
        )
        data = mujoco.MjData(host_model)
        clearance = []
        for qpos in np.asarray(out.qpos[1:], np.float64):
            data.qpos[:] = qpos
            mujoco.mj_kinematics(host_model, data)
            clearance.append(host_clearance(host_model, data, task.obstacles))
        assert float(out.obstacle_distance) == pytest.approx(min(clearance), abs=1e-4)
        distances.append(float(out.obstacle_distance))
        mjx_data = mjx.kinematics(variant[0], mjx.make_data(variant[0]))
        np.testing.assert_allclose(
            np.asarray(mjx_data.geom_xpos)[list(task.obstacles.obstacle_geoms)],
            data.geom_xpos[list(task.obstacles.obstacle_geoms)],
            atol=1e-5,
        )
    assert len(set(np.round(distances, 4))) == 3


@pytest.mark.e2e
@pytest.mark.parametrize(
    "name, raw",
    [
        ("double_integrator", {"variants": 1, "mass": [dict(body="mass", lower=1.0, upper=1.0)]}),
        (
            "dubins_car",
            {
                "variants": 1,
                "risk": "cvar",
                "alpha": 0.3,
                "position": [dict(prefix="pillar_", lower=[0, 0, 0], upper=[0, 0, 0])],
                "size": [dict(geom="car_geom", lower=1.0, upper=1.0)],
            },
        ),
    ],
)
def test_one_variant_of_zero_width_plans_bit_for_bit_as_the_nominal_task(name, raw):
    nominal = load_task(name)
    robust = dataclasses.replace(
        nominal, randomization=randomize.parse(nominal.mj_model, raw, name)
    )
    config = load_settings(nominal.source, num_samples=32, iterations=3, step_size="mppi")
    a, b = Planner(nominal, config).plan(seed=1), Planner(robust, config).plan(seed=1)
    np.testing.assert_array_equal(a.controls, b.controls)
    for x, y in zip(jax.tree.leaves(a.diagnostics), jax.tree.leaves(b.diagnostics)):
        np.testing.assert_array_equal(x, y)
    assert a.cost == b.cost and math.isfinite(a.cost)


@pytest.mark.e2e
def test_a_held_out_plant_model_is_the_plant(di_task):
    """run_mpc(plant_model=) steps the given variant: the double integrator with twice the mass
    moves by B u / 2 under the first control the planner applied."""
    spec = randomize.parse(
        di_task.mj_model, {"variants": 1, "mass": [dict(body="mass", lower=2.0, upper=2.0)]}, "t"
    )
    heavy = randomize.variant_models(di_task.mj_model, spec).models[0]
    assert heavy.body_mass[1] == 2.0 * di_task.mj_model.body_mass[1]
    planner = Planner(
        di_task, load_settings(di_task.source, num_samples=16, iterations=1, step_size="mppi")
    )
    from mjx_mppi import MpcConfig, run_mpc

    config = MpcConfig(max_steps=2, goal_tolerance=1e-9)
    with pytest.raises(HyperparameterError, match="plant_model must have the task model's"):
        run_mpc(planner, config, plant_model=load_task("dubins_car").mj_model)
    with pytest.raises(HyperparameterError, match="plant_model must be a mujoco.MjModel"):
        run_mpc(planner, dataclasses.replace(config, plant="mjx"), plant_model=heavy)
    result = run_mpc(planner, config, seed=0, plant_model=heavy)
    u0 = result.controls[0, 0]
    np.testing.assert_allclose(result.qpos[1], [2.5 + 0.5 * u0 / 2.0], atol=1e-6)
    np.testing.assert_allclose(result.qvel[1], [u0 / 2.0], atol=1e-6)
