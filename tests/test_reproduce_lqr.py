"""The LQR figure script: its linear rollout matches MJX, and a quick run writes the record."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_mppi.sim._rollout import CONTROL_BOUND

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
from lqr_linear_rollout import free_response, make_linear_rollout  # noqa: E402


@pytest.fixture(scope="module")
def linear_rollout(di_task, di_qp):
    return make_linear_rollout(di_task, di_qp)


def test_free_response_is_the_double_integrator_powers(di_qp):
    F = free_response(di_qp, 2)
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    for t in (1, 2, 10):
        np.testing.assert_allclose(F[2 * (t - 1) : 2 * t], np.linalg.matrix_power(A, t), atol=1e-5)


@pytest.mark.parametrize("start", [None, ([-1.0], [0.5])], ids=["task start", "other start"])
def test_linear_rollout_matches_mjx_on_random_controls(di_task, di_rollout, linear_rollout, start):
    qpos0, qvel0 = (di_task.qpos0, di_task.qvel0) if start is None else start
    rng = np.random.default_rng(4)
    controls = np.concatenate(
        [rng.normal(0.0, 0.3, (96, 10, 1)), rng.normal(0.0, 0.8, (32, 10, 1))]
    )
    expected = di_rollout(controls, qpos0=qpos0, qvel0=qvel0)
    got = linear_rollout(
        jnp.asarray(controls, jnp.float32),
        jnp.asarray(qpos0, jnp.float32),
        jnp.asarray(qvel0, jnp.float32),
    )
    feasible = np.asarray(expected.feasible)
    assert 0.2 < feasible.mean() < 0.8, "the controls should mix feasible and infeasible sequences"
    np.testing.assert_array_equal(np.asarray(got.feasible), feasible)
    # Outside ctrlrange MuJoCo clamps the control and the linear model does not; both reject it.
    in_bounds = (np.abs(controls) <= 1.0).all(axis=(1, 2))
    assert 0 < in_bounds.sum() < len(controls)
    np.testing.assert_allclose(
        np.asarray(got.cost)[in_bounds], np.asarray(expected.cost)[in_bounds], rtol=1e-5
    )
    np.testing.assert_allclose(
        np.asarray(got.qpos)[in_bounds], np.asarray(expected.qpos)[in_bounds], atol=1e-4
    )
    np.testing.assert_array_equal(
        np.asarray(got.violation)[in_bounds], np.asarray(expected.violation)[in_bounds]
    )
    np.testing.assert_array_equal(
        np.asarray(got.violation) & CONTROL_BOUND, np.asarray(expected.violation) & CONTROL_BOUND
    )


def _quick_run(out, run):
    return run(
        [sys.executable, str(REPO / "scripts" / "reproduce_lqr.py"), "--quick", "--out", str(out)],
        timeout=600,
        text=True,
    )


@pytest.mark.e2e
@pytest.mark.job.with_args(_quick_run)
def test_quick_run_writes_the_figure_and_a_complete_record(job):
    done, tmp_path = job
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads((tmp_path / "lqr_figure.json").read_text())
    assert record["iterations"] == 50 and record["checkpoints"] == [50]
    # The script's own check in float64: MJX and linear costs on random controls, and the means of
    # 20 planner iterations from one seed with each rollout.
    check = record["verification"]
    assert (
        check["feasibility_agrees"]
        and check["violation_bits_agree"]
        and check["max_relative_cost_error"] < 1e-9
    )
    assert check["planner_iterations"] == 20 and check["max_mean_error"] < 1e-9
    assert {"cpu", "versions"} <= record["machine"].keys()
    # The total covers its parts (timed one after another inside it).
    runtime = record["runtime_s"]
    parts = [runtime[k] for k in ("setup", "mppi", "finite_differences")]
    assert min(parts) > 0 and sum(parts) <= runtime["total"]
    policies = {(c["policy"], c["sigma_sq"], c["temperature"]) for c in record["curves"]}
    assert len(policies) == len(record["curves"]) == 9
    for curve in record["curves"]:
        assert {
            "policy",
            "sigma_sq",
            "temperature",
            "eta",
            "L_sigma",
            "gap_at",
            "mean_feasible_at",
            "curve",
            "panels",
        } <= curve.keys()
        assert 0 < curve["L_sigma"] < 1 and np.isfinite(curve["gap_at"]["50"])
        assert curve["curve"]["iteration"][0] == 0 and curve["curve"]["iteration"][-1] == 50
        if curve["policy"] == "lipschitz":
            assert curve["eta"] == pytest.approx(1.0 / curve["L_sigma"], rel=1e-9)
            assert curve["L_sigma_planner"] == pytest.approx(curve["L_sigma"], rel=1e-6)
    assert sum("right" in c["panels"] for c in record["curves"]) == 1
    assert [fd["step"] for fd in record["finite_differences"]] == [1e-3, 5e-4]
    assert all(np.isfinite(fd["gap_at"]["50"]) for fd in record["finite_differences"])
    assert set(record["verdicts"]) == {"left", "middle", "right"}
    assert (tmp_path / "lqr_figure.png").stat().st_size > 10_000
    assert (
        "| panel | curve | L_Sigma | eta | iterate gap@50 |"
        in (tmp_path / "lqr_results.md").read_text()
    )
