"""Control bounds under ``controls = "clip"``: the samples are clipped before they are
scored and before they enter the update, the mean is projected into the box, so the mean, every
plan and every applied control stay in the box; ``"reject"`` keeps the paper's indicator."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from mjx_mppi import MPPI, MpcConfig, Planner, SamplingConfig, load_task, run_mpc
from mjx_mppi.cli import _main as cli
from mjx_mppi.core import log_weights, normalized_weights

# A far target and a tight box: the unconstrained plan pushes well past the box (sigma 3 puts
# most samples outside it), so the box is active at the optimum and a mean that leaves it shows.
TIGHT = 0.25


@pytest.fixture(scope="module")
def tight_file(point_mass_file, tmp_path_factory):
    """The point mass with ctrlrange [-TIGHT, TIGHT] on both motors."""
    folder = tmp_path_factory.mktemp("tight")
    xml = (point_mass_file.parent / "point_mass.xml").read_text()
    (folder / "point_mass.xml").write_text(
        xml.replace('ctrlrange="-1 1"', f'ctrlrange="-{TIGHT} {TIGHT}"')
    )
    (folder / "point_mass.toml").write_text(point_mass_file.read_text())
    return folder / "point_mass.toml"


def _tight_task(tight_file, bounds="clip", horizon=20):
    return load_task(tight_file, control_bounds=bounds, horizon=horizon)


def _in_box(x, bound=TIGHT):
    """Every entry of ``x`` in [-bound, bound] (float32 exact: a clip returns the bound)."""
    x = np.asarray(x)
    return bool(np.all(x >= -bound) and np.all(x <= bound))


@pytest.mark.parametrize(
    "algorithm",
    [
        MPPI(sigma=3.0, temperature=0.01),
        MPPI(sigma=3.0, temperature=0.01, step_size="fixed", eta=1.8),
    ],
    ids=["unit-step", "eta-1.8"],
)
def test_clip_keeps_the_mean_and_the_plan_in_a_tight_box(tight_file, algorithm):
    task = _tight_task(tight_file)
    planner = Planner(task, algorithm, SamplingConfig(num_samples=32, iterations=25, seed=3))
    state, diagnostics = planner.optimize(planner.init(np.full(2, 0.2)))
    means = np.asarray(diagnostics.mean)
    assert _in_box(means) and _in_box(state.theta)
    # The box is active: the mean sits on it (the target is far), not inside by luck.
    assert int(state.iteration) == 25 and np.max(np.abs(means[-1])) == np.float32(TIGHT)
    choice = planner.choose(state)
    assert _in_box(choice.controls) and _in_box(choice.mean)
    # The warm start keeps it too.
    assert _in_box(planner.warm_start(state).theta)


def test_clip_averages_the_clipped_samples(tight_file):
    """The MPPI update under clip, written out: the samples drawn with the update's key, clipped,
    rolled out and weighted; the new mean is their weighted average (eta = 1), which lies inside
    the box without any projection. Averaging the raw samples and clipping after gives another
    mean."""
    planner = Planner(
        _tight_task(tight_file), MPPI(sigma=3.0, temperature=1.0), SamplingConfig(num_samples=32)
    )
    state = planner.init(np.full(2, 0.1))
    sample_key = jax.random.split(state.key, 3)[1]
    raw = state.family.sample(state.theta, sample_key, 32)
    clipped = np.clip(np.asarray(raw), -TIGHT, TIGHT)
    out = planner.rollout(clipped)
    weights = np.asarray(normalized_weights(log_weights(out.cost, out.feasible, 1.0)))
    expected = np.tensordot(weights, clipped, axes=1)
    np.testing.assert_allclose(np.asarray(planner.update(state)[0].theta), expected, atol=1e-6)
    raw_average = np.clip(np.tensordot(weights, np.asarray(raw), axes=1), -TIGHT, TIGHT)
    assert np.max(np.abs(raw_average - expected)) > 0.05


def test_reject_keeps_the_papers_indicator(tight_file):
    """Under reject a sample outside the box has zero weight: the box is never entered by
    clipping, and a mean started outside stays where the update puts it (no projection)."""
    task = _tight_task(tight_file, "reject")
    planner = Planner(
        task, MPPI(sigma=0.1, temperature=0.01), SamplingConfig(num_samples=32, iterations=3)
    )
    state = planner.init(np.full(2, 0.2))
    samples = state.family.sample(state.theta, state.key, 32)
    assert not _in_box(samples)  # the samples themselves are not clipped under reject
    out_of_box = planner.init(np.full(2, 0.5))
    np.testing.assert_array_equal(np.asarray(out_of_box.theta), np.full((20, 2), 0.5, np.float32))


def test_clip_projects_an_initial_mean_outside_the_box(tight_file):
    planner = Planner(_tight_task(tight_file), MPPI(sigma=0.1))
    theta = np.asarray(planner.init([0.5, -2.0]).theta)
    np.testing.assert_array_equal(theta, np.tile(np.float32([TIGHT, -TIGHT]), (20, 1)))


def test_clip_with_cubic_knots_keeps_the_applied_controls_in_the_box(tight_file):
    """Knots are clipped; a cubic spline through knots in the box overshoots between them, and
    that overshoot is clipped where it is applied (the reported mean and plan are clip(B k))."""
    task = _tight_task(tight_file, horizon=12)
    planner = Planner(
        task,
        MPPI(sigma=3.0, temperature=0.01),
        SamplingConfig(num_samples=32, iterations=10, spline="cubic", knots=4, seed=1),
    )
    # Knots on the bounds, picked so that B k overshoots the box at the step where the basis is
    # most negative: upper where B_tk >= 0, lower where it is negative.
    basis = planner.control_map.basis
    assert planner.control_map.overshoot > 0.05
    row = basis[np.argmax(np.sum(np.maximum(-basis, 0.0), axis=1))]
    knots = np.repeat(np.where(row >= 0, TIGHT, -TIGHT)[:, None], 2, axis=1).astype(np.float32)
    raw = np.asarray(planner.control_map.to_controls(knots))
    assert np.max(np.abs(raw)) > TIGHT * 1.05
    state = planner.init()._replace(theta=knots)
    assert _in_box(planner.choose(state).controls)
    state, diagnostics = planner.optimize(planner.init())
    assert _in_box(state.theta) and _in_box(diagnostics.mean)
    assert _in_box(planner.choose(state).controls)


@pytest.mark.e2e
def test_clip_keeps_the_episodes_applied_controls_and_json_in_the_box(
    tight_file, point_mass_file, tmp_path
):
    task = _tight_task(tight_file)
    planner = Planner(
        task, MPPI(sigma=3.0, temperature=0.01), SamplingConfig(num_samples=32, iterations=2)
    )
    result = run_mpc(planner, MpcConfig(max_steps=4, goal_tolerance=0.0))
    assert len(result.controls) == 4 and _in_box(result.controls)
    assert np.max(np.abs(result.controls)) == np.float32(TIGHT)
    # The CLI's JSON reports the controls applied, inside the file's box [-1, 1]; so does the
    # plan's JSON (its "controls", the plan the plant would receive).
    wide = ["--controls", "clip", "--sigma", "3", "--temperature", "0.01", "--samples", "32"]
    out, plan_out = tmp_path / "run.json", tmp_path / "plan.json"
    argv = ["mpc", str(point_mass_file), *wide, "--iterations", "2", "--max-steps", "3"]
    assert cli.main([*argv, "--json", str(out), "--quiet"]) in (0, 1)
    controls = np.asarray(json.loads(out.read_text())["executed_controls"])
    assert controls.shape == (3, 2) and _in_box(controls, 1.0)
    assert np.max(np.abs(controls)) == 1.0
    argv = ["plan", str(point_mass_file), *wide, "--iterations", "3", "--json", str(plan_out)]
    assert cli.main(argv) == 0
    plan = np.asarray(json.loads(plan_out.read_text())["controls"])
    assert plan.shape == (20, 2) and _in_box(plan, 1.0) and np.max(np.abs(plan)) == 1.0
