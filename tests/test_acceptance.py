"""Zero acceptance is never silent: infeasible samples counted by cause, and one line saying why.

The reproduction from the issue: a point mass with ``ctrlrange="-1 1"``, sigma = 1 and
``controls = "reject"`` (tests/conftest.py) rejects every sample. The planner's diagnostics
count the rejected samples per cause, the summaries and JSON report the fractions, and the
command line prints one warning naming the control box, sigma and the options to change.
"""

import json
import statistics
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_mppi import Planner, load_settings, load_task
from mjx_mppi.cli._main import main
from mjx_mppi.cli._summary import LOW_ACCEPTANCE, acceptance_hint
from mjx_mppi.sim._rollout import (
    COLLISION,
    CONSTRAINT,
    CONTROL_BOUND,
    NON_FINITE,
    OVERFLOW,
    STATE_BOUND,
    VIOLATION_NAMES,
    violation_counts,
)
from mjx_mppi.tasks import models_dir


def test_violation_counts_count_each_cause_once_per_sample():
    masks = jnp.array(
        [
            0,
            CONTROL_BOUND,
            CONTROL_BOUND | STATE_BOUND,
            COLLISION,
            NON_FINITE | COLLISION,
            STATE_BOUND,
            OVERFLOW,
            CONSTRAINT | STATE_BOUND,
        ]
    )
    assert list(VIOLATION_NAMES.values()) == [
        "control bound",
        "state bound",
        "non-finite state",
        "collision",
        "Warp buffer overflow",
        "task constraint",
    ]
    np.testing.assert_array_equal(violation_counts(masks), [2, 3, 1, 2, 1, 1])


@pytest.mark.parametrize("controls", ["reject", "clip"])
def test_the_planner_counts_every_rejected_sample_under_its_cause(point_mass_file, controls):
    """The point mass has no state bounds and no obstacles, so under ``reject`` the control box
    is the only cause: its count is exactly the samples not accepted; under ``clip`` none. The
    task file's N = 16, K = 2: the program of the command line's episode below (and of
    tests/test_nominal_controls.py), which the session's compilation cache shares."""
    task = load_task(point_mass_file, control_bounds=controls)
    planner = Planner(task, load_settings(task.source, sigma=0.45))
    n = planner.sampling.num_samples
    d = planner.plan().diagnostics
    assert n == 16 and len(d.acceptance) == 2
    control, state, non_finite, collision, overflow, constraint = np.asarray(d.infeasible_samples).T
    np.testing.assert_allclose(control, n * (1 - np.asarray(d.acceptance)), atol=1e-4)
    assert not (
        state.any() or non_finite.any() or collision.any() or overflow.any() or constraint.any()
    )
    if controls == "reject":
        assert 0 < control.min() and control.max() < n  # P(inside) = 0.974^40 = 0.34 per sample
    else:
        assert not control.any() and np.all(np.asarray(d.acceptance) == 1)


def _task(lower, upper, horizon=20, margin=None):
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    obstacles = None if margin is None else SimpleNamespace(margin=margin)
    return SimpleNamespace(
        ctrl_lower=lower, ctrl_upper=upper, num_decisions=horizon * lower.size, obstacles=obstacles
    )


def test_the_hint_names_the_dominant_cause_and_the_option_to_change():
    config = SimpleNamespace(sigma=1.0)
    causes = dict.fromkeys(VIOLATION_NAMES.values(), 0.0)
    box = acceptance_hint(
        0.0, {**causes, "control bound": 1.0, "state bound": 0.2}, _task([-1, -1], [1, 1]), config
    )
    assert box.startswith(
        "acceptance 0.0% (below 1%): every sample left the control box [-1, 1], [-1, 1]"
    )
    assert (
        "sigma = 1 is large against it" in box
        and "lower --sigma" in box
        and "--controls clip" in box
    )
    state = acceptance_hint(
        0.005, {**causes, "control bound": 0.1, "state bound": 0.9}, _task([-1], [1]), config
    )
    assert (
        "90.0% of the samples left the state bounds" in state
        and "widen them" in state
        and "--initial-ctrl" in state
    )
    hit = acceptance_hint(0.0, {**causes, "collision": 1.0}, _task([-1], [1], margin=0.05), config)
    assert "hit an obstacle (margin 0.05)" in hit and "--samples" in hit
    diverged = acceptance_hint(0.0, {**causes, "non-finite state": 1.0}, _task([-1], [1]), config)
    assert "non-finite rollout" in diverged and "timestep" in diverged
    overflow = acceptance_hint(
        0.0, {**causes, "Warp buffer overflow": 1.0}, _task([-1], [1]), config
    )
    assert (
        "overflowed MuJoCo Warp's contact or constraint buffers" in overflow
        and "--backend jax" in overflow
    )
    # At or above the threshold nothing is said; an unbounded box suggests no sigma.
    assert (
        acceptance_hint(LOW_ACCEPTANCE, {**causes, "control bound": 0.99}, _task([-1], [1]), config)
        is None
    )
    unbounded = acceptance_hint(
        0.0, {**causes, "control bound": 1.0}, _task([-np.inf], [1]), config
    )
    assert "about" not in unbounded and "lower --sigma or use --controls clip" in unbounded


@pytest.mark.parametrize("half_width, horizon, nu", [(1.0, 20, 2), (0.5, 10, 1), (3.0, 1, 1)])
def test_the_suggested_sigma_keeps_half_the_samples_inside_the_box(half_width, horizon, nu):
    task = _task([-half_width] * nu, [half_width] * nu, horizon=horizon)
    hint = acceptance_hint(0.0, {"control bound": 1.0}, task, SimpleNamespace(sigma=10.0))
    sigma = float(hint.split("(about ")[1].split(" ")[0])
    if horizon * nu == 1:  # P(|z| < h / sigma) = 1/2: sigma = h / z_0.75
        assert sigma == pytest.approx(half_width / statistics.NormalDist().inv_cdf(0.75), rel=0.005)
    samples = np.random.default_rng(0).normal(0.0, sigma, (20000, horizon * nu))
    assert np.mean(np.all(np.abs(samples) <= half_width, axis=1)) == pytest.approx(0.5, abs=0.03)


@pytest.mark.e2e
def test_zero_acceptance_is_reported_in_one_line_and_the_suggested_options_fix_it(
    point_mass_file, tmp_path, capsys
):
    """The issue's reproduction (sigma = 1 against a [-1, 1] box under reject): every update of
    the episode is skipped, so the run left nothing to use: exit 3, 0 % acceptance in the summary
    with its cause, one error line on stderr naming the box, sigma and the options (the
    acceptance hint inside it, no separate warning); ``--controls clip`` accepts every sample,
    exits 0 and says nothing."""
    out = tmp_path / "mpc.json"
    assert main(["mpc", str(point_mass_file), "--quiet", "--json", str(out)]) == 3
    captured = capsys.readouterr()
    summary = json.loads(out.read_text())
    assert (
        summary["mean_acceptance"] == 0.0 and summary["infeasible_by_cause"]["control bound"] == 1.0
    )
    assert summary["control_bounds"] == "reject" and summary["horizon"] == 20
    assert summary["updates_applied"] == 0 and summary["acceptance_hint"] in summary["no_result"]
    assert "acceptance      0.0% mean (infeasible: control bound 100.0%)" in captured.out
    lines = [line for line in captured.err.splitlines() if line.startswith("mjx-mppi:")]
    assert lines == [f"mjx-mppi: error: {summary['no_result']}"]
    assert (
        "every sample left the control box [-1, 1], [-1, 1]" in lines[0]
        and "--controls clip" in lines[0]
    )

    assert (
        main(["mpc", str(point_mass_file), "--quiet", "--json", str(out), "--controls", "clip"])
        == 0
    )
    captured = capsys.readouterr()
    summary = json.loads(out.read_text())
    assert summary["control_bounds"] == "clip" and summary["mean_acceptance"] == 1.0
    assert summary["acceptance_hint"] is None and "warning" not in captured.err
    assert set(summary["infeasible_by_cause"].values()) == {0.0}


def test_a_hint_never_repeats_the_sigma_given_nor_rounds_to_every_sample():
    """At the sigma the box hint would suggest, the hint says why that is not enough instead of
    suggesting it again; 99.8% infeasible is "99.8%", not "100%"."""
    task = _task([-1], [1], horizon=10)
    suggested = acceptance_hint(0.0, {"control bound": 1.0}, task, SimpleNamespace(sigma=10.0))
    sigma = float(suggested.split("(about ")[1].split(" ")[0])
    again = acceptance_hint(0.002, {"control bound": 0.998}, task, SimpleNamespace(sigma=sigma))
    assert "about" not in again and f"at sigma = {sigma:g}" in again and "box's edge" in again
    assert "99.8% of the samples" in again


def test_overlapping_causes_are_labelled_so():
    from mjx_mppi.cli._summary import _acceptance_line

    line = _acceptance_line(
        "mean", {"mean_acceptance": 0.2, "infeasible_by_cause": {"a": 0.8, "b": 0.8}}
    )
    assert "(infeasible, overlapping causes: a 80.0%, b 80.0%)" in line
    single = _acceptance_line("mean", {"mean_acceptance": 0.2, "infeasible_by_cause": {"a": 0.8}})
    assert "(infeasible: a 80.0%)" in single


def _planner_like(policy, eta=1.0, sigma=0.3):
    return SimpleNamespace(algorithm=SimpleNamespace(step_policy=policy, eta=eta, sigma=sigma))


def test_the_hint_names_a_step_size_or_a_timestep_that_is_the_cause(tmp_path):
    from mjx_mppi import make_task
    from mjx_mppi.cli._summary import cause_hint

    task = load_task("double_integrator")
    collapse = [0.2, 0.0, 0.0]
    hint = cause_hint(task, _planner_like("fixed", eta=1e30), collapse, {"state bound": 0.8})
    assert "the step size is the likely cause" in hint and "eta = 1e+30" in hint
    assert "--step-size lipschitz" in hint
    # eta = 1 (MPPI's own step), or an acceptance that never collapsed: not the step size.
    assert cause_hint(task, _planner_like("fixed", eta=1.0), collapse, {}) is None
    assert cause_hint(task, _planner_like("fixed", eta=5.0), [0.2, 0.3], {}) is None
    # A timestep of 1e6 s: tiny controls fly out of the state bounds; at 1 s they do not.
    xml = (models_dir() / "double_integrator.xml").read_text()
    (tmp_path / "huge.xml").write_text(xml.replace('timestep="1"', 'timestep="1e6"'))
    bounds = dict(qpos_lower=[-10.0], qpos_upper=[10.0])
    huge = make_task(tmp_path / "huge.xml", horizon=10, **bounds)
    fine = make_task(models_dir() / "double_integrator.xml", horizon=10, **bounds)
    stuck = [0.0, 0.0]
    hint = cause_hint(huge, _planner_like("mppi"), stuck, {"state bound": 1.0})
    assert "the timestep is the likely cause" in hint and "(now 1e+06 s)" in hint
    assert cause_hint(fine, _planner_like("mppi"), stuck, {"state bound": 1.0}) is None
