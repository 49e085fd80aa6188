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
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest


REPO = Path(__file__).resolve().parents[1]
SEED = 0
# Seed 0, K = 10: 510.06 measured; route A costs 502-515, route B 745-762 (see above).
K10_EXECUTED_COST_BELOW = 530.0


def _quick_run(out, run):
    return run([sys.executable, str(REPO / "scripts" / "reproduce_dubins.py"), "--quick", "--out", str(out)], timeout=300, text=True)


@pytest.mark.slow
@pytest.mark.background.with_args(_quick_run)
def test_quick_run_writes_the_table_the_record_and_the_figure(background):
    done, tmp_path = background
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
        # Compilation is timed apart from the episode: 3 steps of N = 64 take far less than
        # compiling the step (a wrong split, or no timing, fails this).
        assert summary["compile_time_s"] == episode["compile_time_s"] > episode["wall_time_s"]
        assert summary["episodes"] == 1
    assert set(record["verdicts"]) == {"average_plan_cost", "executed_cost", "routes", "runtime", "acceptance"}
    assert (tmp_path / "dubins_trajectories.png").stat().st_size > 20_000
    table = (tmp_path / "dubins_table.md").read_text()
    assert "| method | runtime per episode (s) |" in table and "M-MPPI (K = 10)" in table


# The two closed-loop episodes run in one subprocess (a background job, tests/conftest.py) at
# the task file's settings, on one CPU device as in this process; the tests read its JSON.
EPISODES = textwrap.dedent(
    """
    import json, sys
    from mjx_mppi import MpcConfig, Planner, PlannerConfig, load_task, run_mpc

    task = load_task("dubins_car")
    out = {}
    for iterations in (10, 1):
        planner = Planner(task, PlannerConfig.for_task(task, iterations=iterations))
        e = run_mpc(planner, MpcConfig.for_task(task, plant="mujoco"), seed=int(sys.argv[1]))
        out[iterations] = dict(success=bool(e.success), reason=e.reason, collisions=int(e.collisions),
                               min_clearance=float(e.clearance.min()), executed_cost=float(e.executed_cost))
    print(json.dumps(out))
    """
)


def _k10_and_k1_episodes(out, run):
    done = run([sys.executable, "-c", EPISODES, str(SEED)], drop_env=("XLA_FLAGS",), env_changes={"JAX_PLATFORMS": "cpu"},
               text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture
def episodes(background):
    by_iterations, _ = background
    return {int(k): SimpleNamespace(**v) for k, v in by_iterations.items()}


@pytest.mark.slow
@pytest.mark.background.with_args(_k10_and_k1_episodes)
def test_ten_step_mppi_reaches_the_goal_without_collision_below_the_measured_cost(episodes):
    k10 = episodes[10]
    assert k10.success, k10.reason
    assert k10.collisions == 0 and k10.min_clearance >= 0.0
    assert k10.executed_cost < K10_EXECUTED_COST_BELOW


@pytest.mark.slow
@pytest.mark.background.with_args(_k10_and_k1_episodes)
def test_one_step_mppi_is_not_cheaper_than_ten_steps_at_the_same_seed(episodes):
    k1, k10 = episodes[1], episodes[10]
    assert k1.success and k1.collisions == 0
    assert k1.executed_cost >= k10.executed_cost
