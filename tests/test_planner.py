"""The preconditioned-gradient planner on MJX rollouts: K iterations in one loop, diagnostics,
infeasible iterations, the stopping rule, the paper's LQR optimality gap and hyperparameter
validation (the MPPI identity, the Gaussian tilt and Theorem 1 against closed forms:
tests/test_theory.py)."""

import dataclasses
import json
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import FAST_COMPILE_XLA_FLAGS
from mjx_mppi import HyperparameterError, Planner, Settings
from mjx_mppi.baselines._baselines import solve_qp
from mjx_mppi.core._types import NO_FEASIBLE_SAMPLE


def test_k_iterations_equal_k_single_updates_bitwise(small_planner):
    state = small_planner.init()
    looped, diagnostics = small_planner.optimize(state)
    single = state
    for k in range(small_planner.sampling.iterations):
        single, info = small_planner.update(single)
        np.testing.assert_array_equal(np.asarray(diagnostics.mean[k]), np.asarray(info.mean))
        np.testing.assert_array_equal(
            np.asarray(diagnostics.free_energy[k]), np.asarray(info.free_energy)
        )
    np.testing.assert_array_equal(np.asarray(looped.theta), np.asarray(single.theta))
    np.testing.assert_array_equal(
        np.asarray(looped.best_controls), np.asarray(single.best_controls)
    )


def test_chunks_sized_by_a_time_budget_run_the_same_iterations_bitwise(small_planner):
    """``run_chunks(seconds=...)``: the first two chunks run 10 iterations, then as many as fit
    the budget (a microsecond: one), and the iterates are those of fixed chunks, bit for bit
    (the same compiled loop, the count of steps an input)."""
    state = small_planner.init()
    fixed = list(small_planner.run_chunks(state, chunk=20, iterations=24))
    timed = list(small_planner.run_chunks(state, chunk=20, iterations=24, seconds=1e-6))
    assert [len(d.free_energy) for _, d in fixed] == [20, 4]
    assert [len(d.free_energy) for _, d in timed] == [10, 10, 1, 1, 1, 1]
    np.testing.assert_array_equal(np.asarray(fixed[-1][0].theta), np.asarray(timed[-1][0].theta))
    joined = np.concatenate([d.free_energy for _, d in timed])
    np.testing.assert_array_equal(np.concatenate([d.free_energy for _, d in fixed]), joined)


def test_diagnostics_are_consistent(small_planner):
    result = small_planner.plan()
    d = result.diagnostics
    assert result.iterations == 5 and d.free_energy.shape == (5,)
    assert np.all((d.acceptance >= 0) & (d.acceptance <= 1))
    assert np.all((d.ess >= 1) & (d.ess <= 64 + 1e-3))
    assert np.all(d.status == 0) and np.all(np.isfinite(d.grad_norm))
    assert np.all(
        np.isnan(d.lipschitz_estimate)
    )  # opt-in diagnostic (ExecutionConfig.curvature_diagnostic)
    assert result.feasible
    check_plan_source(small_planner, result)
    # And the other policy, on the same samples. plan_choice is read after the K-loop, so the
    # other planner's ``optimize`` is small_planner's program (the session's compilation cache
    # has it); its own choice runs in ``summarize``, as in the command line's plan.
    other = "best" if small_planner.sampling.plan_choice == "mean" else "mean"
    planner = Planner(
        small_planner.task,
        small_planner.algorithm,
        dataclasses.replace(small_planner.sampling, plan_choice=other),
    )
    state, diagnostics = planner.optimize(planner.init())
    check_plan_source(
        planner,
        planner.result(planner.summarize(state, diagnostics, planner.sampling.iterations), state),
    )


def check_plan_source(planner, result):
    """The plan is the candidate the policy picks. ``plan_choice="best"`` (the only policy
    before ``SamplingConfig.plan_choice``): the final mean if feasible and no worse than the best
    feasible sample seen, else that sample, so never worse than a recorded sample.
    ``"mean"``: the final mean, always. The mean is rolled out here again."""
    choice = planner.sampling.plan_choice
    again = planner.rollout(
        np.stack([result.final_mean] * 2), planner.task.qpos0, planner.task.qvel0
    )
    mean_cost, mean_feasible = float(again.cost[0]), bool(again.feasible[0])
    assert (
        mean_cost == pytest.approx(result.final_mean_cost, rel=1e-6)
        and mean_feasible == result.final_mean_feasible
    )
    best_sample_cost = result.best_sample_cost
    assert best_sample_cost == pytest.approx(np.min(result.diagnostics.best_sample_cost), rel=1e-6)
    use_mean = choice == "mean" or (mean_feasible and mean_cost <= best_sample_cost)
    assert result.source == ("mean" if use_mean else "best_sample"), choice
    assert result.cost == pytest.approx(mean_cost if use_mean else best_sample_cost, rel=1e-6)
    if use_mean:
        np.testing.assert_array_equal(result.controls, result.final_mean)
    else:  # the best sample seen: its own rollout has the reported cost
        replay = planner.rollout(np.stack([result.controls] * 2))
        assert float(replay.cost[0]) == pytest.approx(best_sample_cost, rel=1e-6) and bool(
            replay.feasible[0]
        )
    if choice == "best":
        assert result.cost <= np.min(result.diagnostics.best_sample_cost) + 1e-5


def test_all_samples_infeasible_skips_the_update_without_nan(small_planner):
    # A mean far outside |u| <= 1: with sigma = 0.3 no sample is within the control bounds.
    start = np.full((10, 1), 5.0)
    state = small_planner.init(start)
    new_state, info = small_planner.update(state)
    assert int(info.status) == NO_FEASIBLE_SAMPLE and float(info.acceptance) == 0.0
    np.testing.assert_array_equal(np.asarray(new_state.theta), start.astype(np.float32))
    # L_hat is NaN by design here: "not computed" (opt-in diagnostic), not a fault.
    assert np.isnan(float(info.lipschitz_estimate))
    for leaf in jax.tree.leaves(new_state._replace(key=None)) + list(
        info._replace(lipschitz_estimate=0.0)
    ):
        assert not np.isnan(np.asarray(leaf)).any()
    result = small_planner.plan(start)
    assert not result.feasible and not np.isnan(result.controls).any()


def test_many_infeasible_iterations_keep_the_last_usable_plan(small_planner):
    state, _ = small_planner.optimize(small_planner.init())
    assert np.isfinite(float(state.best_cost))
    # Move the start outside the state bounds' reach: x0 = 4.9, v0 = 1 leaves [-5, 5] at once.
    stuck = state._replace(qpos0=state.qpos0 * 0 + 4.9, qvel0=state.qvel0 * 0 + 1.0)
    after, info = small_planner.optimize(stuck)
    assert np.all(np.asarray(info.status) == NO_FEASIBLE_SAMPLE)
    np.testing.assert_array_equal(np.asarray(after.theta), np.asarray(state.theta))
    np.testing.assert_array_equal(np.asarray(after.best_controls), np.asarray(state.best_controls))
    assert not any(np.isnan(np.asarray(x)).any() for x in info._replace(lipschitz_estimate=0.0))


def test_early_stop_on_the_preconditioned_gradient_norm(small_planner):
    """A tolerance above any ||grad F_hat||_P stops the K = 5 loop after its first iteration;
    at tolerance 0 all five run. The tolerance is a state array: one compiled step for both."""
    state = small_planner.init()
    loose = state._replace(
        hyper=state.hyper._replace(tolerance=jnp.asarray(1e6, state.hyper.tolerance.dtype))
    )
    result = small_planner.plan(state=loose)
    assert result.converged and result.iterations == 1
    result = small_planner.plan(state=state)
    assert float(state.hyper.tolerance) == 0.0 and not result.converged and result.iterations == 5


# The paper's LQR run (N = 1000, 2000 iterations: the longest in-process plan) runs in a
# subprocess, a job (tests/conftest.py), on one CPU device as in this process.
PAPER_LQR_RUN = textwrap.dedent(
    """
    import json
    from mjx_mppi import load_settings, load_task

    # The task file's settings (the paper's), 1000 of its 2000 iterations: the iterate's gap
    # has reached its plateau by then (docs/lqr_results.md: gap@1000 = gap@20000 within 2 %).
    settings = load_settings("double_integrator", iterations=1000)
    planner = settings.planner(load_task("double_integrator"))
    result = planner.plan()
    print(json.dumps(dict(step_size=planner.algorithm.step_size,
                          iterations=planner.sampling.iterations,
                          lipschitz=planner.lipschitz, feasible=result.feasible, cost=result.cost,
                          source=result.source, best_sample_cost=result.best_sample_cost,
                          controls=result.controls.tolist())))
    """
)


def _paper_lqr_run(out, run):
    done = run(
        [sys.executable, "-c", PAPER_LQR_RUN],
        env_changes={"XLA_FLAGS": FAST_COMPILE_XLA_FLAGS, "JAX_PLATFORMS": "cpu"},
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.e2e
@pytest.mark.job.with_args(_paper_lqr_run)
def test_lqr_reaches_the_papers_optimality_gap(job, di_qp):
    """The paper's settings (N=1000, sigma^2=1e-4, tau=1, eta=1/L), 1000 iterations: the plan
    applied is the mean iterate (Algorithm 1), on the plateau of its gap (below 0.05, the
    figure's seed mean being 0.028); the best single sample seen (reported, not applied) is
    closer."""
    run, _ = job
    assert run["step_size"] == "lipschitz" and run["iterations"] == 1000
    _, f_star = solve_qp(di_qp)
    assert run["lipschitz"] == pytest.approx(
        1 - 1 / (1 + 1e-4 * np.linalg.eigvalsh(di_qp.Q)[-1]), rel=1e-4
    )
    controls = np.asarray(run["controls"])
    assert run["source"] == "mean" and run["feasible"]
    assert 0 < run["cost"] - f_star < 0.05  # the zero mean it starts from has gap 53.9
    # f* = 8.58375 bounds every feasible cost.
    assert f_star - 1e-6 <= run["best_sample_cost"] < run["cost"]
    assert di_qp.objective(controls) == pytest.approx(run["cost"], rel=1e-5)
    assert di_qp.is_feasible(controls, tol=1e-5)


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(temperature=0.0), "temperature"),
        (dict(temperature=-1.0), "temperature"),
        (dict(sigma=0.0), "sigma"),
        (dict(sigma=[0.1, -0.1]), "sigma"),
        (dict(num_samples=1), "num_samples"),
        (dict(num_samples=33), "num_samples must be even"),
        (dict(eta=0.0), "eta"),
        (dict(tolerance=-1e-3), "tolerance"),
        (dict(iterations=0), "iterations"),
        (dict(step_size="newton"), "step_size"),
        (dict(temperature=float("nan")), "temperature"),
    ],
)
def test_bad_hyperparameters_raise_before_compiling(changes, field):
    with pytest.raises(HyperparameterError, match=field):
        Settings().replace(**changes)


def test_diameter_policy_uses_theorem_2_bound(di_task):
    planner = Planner(
        di_task, Settings().replace(num_samples=64, iterations=1, sigma=0.5, step_size="diameter")
    )
    planner.init()
    diameter_sq = 10 * 2.0**2 / 0.25
    assert planner.lipschitz == pytest.approx(max(1.0, diameter_sq / 4 - 1))
