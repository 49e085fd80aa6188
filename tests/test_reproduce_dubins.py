"""The Dubins table script (a quick run writes a complete record and the figure), and a seeded
closed-loop regression of the Dubins task with the C MuJoCo plant.

The regression is seed 0 of docs/dubins_table.md's rows MPPI (K = 1, mean) and M-MPPI (K = 10,
mean) at the task file's settings (N = 1024, sigma = 2, tau = 1: the tuning rule's choice),
regression values: K = 1 route A, 18 steps, executed cost 509.21;
K = 10 route B, 25 steps, executed cost 792.29; both reach the goal without a collision. Over
the table's 20 seeds K = 10 is NOT cheaper than K = 1 for the paper's plan (the mean):
K = 1 minus K = 10 = +17.9 [-47.6, +83.4]; the test pins the seed, it claims no ordering.
"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest

from conftest import FAST_COMPILE_XLA_FLAGS

REPO = Path(__file__).resolve().parents[1]
SEED = 0
# Seed 0's executed cost from scripts/reproduce_dubins.py (its table's JSON).
# Route A costs 500-515, route B over 700, so 1 % tells the routes apart with room for float32.
MEASURED_EXECUTED_COST = {1: 509.2128, 10: 792.2875}


def _quick_run(out, run):
    return run(
        [
            sys.executable,
            str(REPO / "scripts" / "reproduce_dubins.py"),
            "--quick",
            "--out",
            str(out),
        ],
        timeout=600,
        text=True,
    )


@pytest.mark.e2e
@pytest.mark.job.with_args(_quick_run)
def test_quick_run_writes_the_table_the_record_and_the_figure(job):
    done, tmp_path = job
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads((tmp_path / "dubins_table.json").read_text())
    assert {
        "settings",
        "log_mppi",
        "definitions",
        "paper_table",
        "methods",
        "verdicts",
        "figure",
        "machine",
        "date",
        "runtime_s",
        "rules",
        "grid",
        "comparisons",
        "tolerance",
    } <= record.keys()
    assert record["quick"] and record["seeds"] == [0, 1] and record["settings"]["plant"] == "mujoco"
    assert {"cpu", "cpu_cores", "device", "versions"} <= record["machine"].keys() and record[
        "machine"
    ]["versions"]["jax"]
    assert record["log_mppi"]["variance"] == pytest.approx(
        record["settings"]["sigma"] ** 2, rel=1e-5
    )
    # The grid: every cell published, the table run at the cell the rule chose.
    grid = record["grid"]
    assert len(grid["cells"]) == len(grid["sigmas"]) * len(grid["taus"]) == 15 and grid[
        "tuning_seeds"
    ] == [1000, 1001]
    assert (record["settings"]["sigma"], record["settings"]["temperature"]) == (
        grid["chosen"]["sigma"],
        grid["chosen"]["tau"],
    )
    assert {"k", "n", "rate", "lo", "hi"} <= grid["cells"][0]["summary"]["success"].keys()
    assert list(record["methods"]) == [
        "mppi_k1",
        "log_mppi_k1",
        "m_mppi_k5",
        "m_mppi_k10",
        "mppi_k1_best",
        "log_mppi_k1_best",
        "m_mppi_k5_best",
        "m_mppi_k10_best",
        "mppi_k1_budget",
        "m_mppi_k10_tol",
    ]
    assert [m["iterations"] for m in record["methods"].values()] == [
        1,
        1,
        5,
        10,
        1,
        1,
        5,
        10,
        1,
        10,
    ]
    assert [m["plan_choice"] for m in record["methods"].values()] == ["mean"] * 4 + ["best"] * 4 + [
        "mean"
    ] * 2
    assert (
        record["methods"]["mppi_k1_budget"]["num_samples"]
        == 10 * record["methods"]["mppi_k1"]["num_samples"]
    )
    assert (
        record["tolerance"] > 0
        and record["methods"]["m_mppi_k10_tol"]["tolerance"] == record["tolerance"]
    )
    for key, method in record["methods"].items():
        episodes = method["episodes"]
        assert [e["seed"] for e in episodes] == [0, 1]
        for episode in episodes:
            assert {
                "seed",
                "route",
                "steps",
                "success",
                "wall_time_s",
                "compile_time_s",
                "mean_acceptance",
                "average_plan_cost",
                "executed_cost",
                "collisions",
                "best_sample_steps",
                "mean_iterations",
                "path",
            } <= episode.keys()
            assert (
                episode["steps"] == 3
                and len(episode["path"]) == 4
                and 0 <= episode["mean_acceptance"] <= 1
            )
            assert 1 <= episode["mean_iterations"] <= method["iterations"]
            if method["plan_choice"] == "mean":
                assert episode["best_sample_steps"] == 0
        summary = method["summary"]
        for metric in ("wall_time_s", "mean_acceptance", "average_plan_cost", "executed_cost"):
            values = [e[metric] for e in episodes]
            assert (
                summary[metric]["mean"] == pytest.approx(sum(values) / 2)
                and summary[metric]["n"] == 2
            )
            assert summary[metric]["lo"] <= summary[metric]["mean"] <= summary[metric]["hi"]
        assert (
            summary["success"]["n"] == summary["episodes"] == 2
            and 0 <= summary["success"]["lo"] <= summary["success"]["hi"] <= 1
        )
        # Compilation is timed apart from the episode: 3 steps of N = 64 take far less than
        # compiling the step (a wrong split, or no timing, fails this). MPPI (K = 1, mean) reuses
        # the grid's compiled planner and the stopping-rule row the K = 10 one: they compile
        # nothing.
        if key in ("mppi_k1", "m_mppi_k10_tol"):
            assert summary["compile_time_s"] < 1.0
        else:
            assert (
                summary["compile_time_s"]
                == episodes[0]["compile_time_s"]
                > episodes[0]["wall_time_s"]
            )
    assert {
        "cost_falls_with_k_mean",
        "acceptance_rises_with_k_mean",
        "log_mppi_vs_mppi_mean",
        "cost_falls_with_k_best",
        "acceptance_rises_with_k_best",
        "log_mppi_vs_mppi_best",
        "best_vs_mean",
        "equal_budget",
        "stopping_rule",
    } == set(record["verdicts"])
    assert (tmp_path / "dubins_trajectories.png").stat().st_size > 20_000
    table = (tmp_path / "dubins_table.md").read_text()
    assert "## Rules, fixed before the run" in table and table.index("Tuning rule") < table.index(
        "## Tuning grid"
    ) < table.index("## Table")
    assert "| method | plan | N | success |" in table and "M-MPPI (K = 10)" in table


# The two closed-loop episodes run in one subprocess (a job job, tests/conftest.py) at
# the task file's settings, on one CPU device as in this process; the tests read its JSON.
EPISODES = textwrap.dedent(
    """
    import json, sys
    from mjx_mppi import MpcConfig, Planner, Settings, load_settings, load_task, run_mpc

    task = load_task("dubins_car")
    out = {}
    for iterations in (10, 1):
        planner = Planner(task, load_settings(task.source, iterations=iterations))
        e = run_mpc(planner, load_settings(task.source, plant="mujoco").mpc, seed=int(sys.argv[1]))
        out[iterations] = dict(success=bool(e.success), reason=e.reason,
                               collisions=int(e.collisions),
                               min_clearance=float(e.clearance.min()),
                               executed_cost=float(e.executed_cost))
    print(json.dumps(out))
    """
)


def _k10_and_k1_episodes(out, run):
    done = run(
        [sys.executable, "-c", EPISODES, str(SEED)],
        env_changes={"XLA_FLAGS": FAST_COMPILE_XLA_FLAGS, "JAX_PLATFORMS": "cpu"},
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture
def episodes(job):
    by_iterations, _ = job
    return {int(k): SimpleNamespace(**v) for k, v in by_iterations.items()}


@pytest.mark.e2e
@pytest.mark.job.with_args(_k10_and_k1_episodes)
@pytest.mark.parametrize("iterations", [1, 10])
def test_seed_zero_episode_reaches_the_goal_without_collision_at_the_measured_cost(
    episodes, iterations
):
    episode = episodes[iterations]
    assert episode.success, episode.reason
    assert episode.collisions == 0 and episode.min_clearance >= 0.0
    assert episode.executed_cost == pytest.approx(MEASURED_EXECUTED_COST[iterations], rel=0.01)
