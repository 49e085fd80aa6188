"""The Dubins table script (a quick run writes a complete record and the figure), and a seeded
closed-loop regression of the Dubins task with the C MuJoCo plant.

Closed-loop survey behind the thresholds (task-file settings, N = 1024, sigma = 1.5, tau = 10,
C MuJoCo plant, seeds 0..7, this repository's two-core CPU):

- K = 10 took route A (the narrow gate) in 8/8 seeds, reached the goal disk in 17-18 steps
  with no collision, executed cost 502.1 to 510.1 (seed 0: 510.06).
- K = 1 took route A in 4/8 seeds (executed cost 508.0 to 514.7) and route B in 4/8
  (745.4 to 761.7; seed 0: 761.74, route B).
- Executed cost, K = 1 minus K = 10 at the same seed: >= +2.7 for all 8 seeds, +251.7 at seed 0.
  The average plan cost is NOT ordered at every seed (seed 1: K = 1 181.0, K = 10 185.2), so
  it is not asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mjx_mppi import MpcConfig, run_mpc
from mjx_mppi import Planner, PlannerConfig
from mjx_mppi import load_task

REPO = Path(__file__).resolve().parents[1]
SEED = 0
# Seed 0, K = 10: 510.06 measured; route A costs 502-515, route B 745-762 (see above).
K10_EXECUTED_COST_BELOW = 530.0


def test_quick_run_writes_the_table_the_record_and_the_figure(tmp_path):
    done = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "reproduce_dubins.py"), "--quick", "--out", str(tmp_path)],
        timeout=300,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads((tmp_path / "dubins_table.json").read_text())
    assert {"settings", "log_mppi", "definitions", "paper_table", "methods", "verdicts", "figure", "machine", "date", "runtime_s"} <= record.keys()
    assert record["quick"] and record["seeds"] == [0] and record["settings"]["plant"] == "mujoco"
    assert {"cpu", "cpu_cores", "versions"} <= record["machine"].keys() and record["machine"]["versions"]["jax"]
    assert record["log_mppi"]["variance"] == pytest.approx(record["settings"]["sigma"] ** 2, rel=1e-5)
    assert list(record["methods"]) == ["mppi_k1", "log_mppi_k1", "m_mppi_k5", "m_mppi_k10"]
    assert [m["iterations"] for m in record["methods"].values()] == [1, 1, 5, 10]
    for method in record["methods"].values():
        (episode,) = method["episodes"]
        assert {"seed", "route", "steps", "success", "wall_time_s", "compile_time_s", "mean_acceptance", "average_plan_cost", "executed_cost", "collisions", "path"} <= episode.keys()
        assert episode["steps"] == 3 and len(episode["path"]) == 4 and 0 <= episode["mean_acceptance"] <= 1
        summary = method["summary"]
        for metric in ("wall_time_s", "mean_acceptance", "average_plan_cost", "executed_cost"):
            assert summary[metric]["mean"] == pytest.approx(episode[metric]) and summary[metric]["std"] is None
        assert summary["compile_time_s"] > 0 and summary["episodes"] == 1
    assert set(record["verdicts"]) == {"average_plan_cost", "executed_cost", "routes", "runtime", "acceptance"}
    assert (tmp_path / "dubins_trajectories.png").stat().st_size > 20_000
    table = (tmp_path / "dubins_table.md").read_text()
    assert "| method | runtime per episode (s) |" in table and "M-MPPI (K = 10)" in table


@pytest.fixture(scope="module")
def dubins_task():
    return load_task("dubins_car")


def episode(task, iterations):
    planner = Planner(task, PlannerConfig.for_task(task, iterations=iterations))
    return run_mpc(planner, MpcConfig.for_task(task, plant="mujoco"), seed=SEED)


@pytest.fixture(scope="module")
def k10_episode(dubins_task):
    return episode(dubins_task, 10)


def test_ten_step_mppi_reaches_the_goal_without_collision_below_the_measured_cost(k10_episode):
    assert k10_episode.success, k10_episode.reason
    assert k10_episode.collisions == 0 and k10_episode.clearance.min() >= 0.0
    assert k10_episode.executed_cost < K10_EXECUTED_COST_BELOW


def test_one_step_mppi_is_not_cheaper_than_ten_steps_at_the_same_seed(dubins_task, k10_episode):
    k1 = episode(dubins_task, 1)
    assert k1.success and k1.collisions == 0
    assert k1.executed_cost >= k10_episode.executed_cost
