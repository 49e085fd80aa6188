"""``[planner.model]``: solver options of the model the rollouts step, never of the plant's.

The options reach the rollouts (a tolerance no iteration can beat leaves the solver idle, so
the cart-pole's joint limit stops holding in the plan's states), the plants keep the MJCF as
written (the MJX plant's model and the C MuJoCo plant's executed path stay inside the limit),
and bad tables are one-line ``TaskError``s naming the key.
"""

from __future__ import annotations

import numpy as np
import pytest

from mjx_mppi import MpcConfig, Planner, TaskError, load_settings, load_task, make_task, run_mpc
from mjx_mppi.mpc._mjx_plant import _plant_model
from mjx_mppi.sim import make_rollout
from mjx_mppi.tasks import models_dir

CARTPOLE = models_dir() / "cartpole_swingup.xml"
# The cart starts 0.1 m from its rail's end and the command pushes it there at full force.
NEAR_LIMIT = {"horizon": 6, "qpos0": [1.4, 0.0], "control_bounds": "clip"}
IDLE_SOLVER = {"tolerance": 1e10}  # converged before its first iteration: no limit force


def test_a_task_file_table_sets_the_planning_model_only(tmp_path):
    path = tmp_path / "cartpole.toml"
    path.write_text(
        f'model = "{CARTPOLE}"\nhorizon = 5\n[bounds]\ncontrols = "clip"\n'
        "[planner]\nnum_samples = 8\n[planner.model]\niterations = 3\nls_iterations = 5\n"
        'solver = "cg"\n'
    )
    task = load_task(path)
    assert task.planning_options == {"iterations": 3, "ls_iterations": 5, "solver": "cg"}
    planning, plant = task.planning_mj_model.opt, task.mj_model.opt
    assert (planning.iterations, planning.ls_iterations, planning.solver) == (3, 5, 1)
    assert (plant.iterations, plant.ls_iterations, plant.solver) == (100, 50, 2)  # the MJCF's
    assert task.mjx_model_for().opt.iterations == 3
    assert task.mjx_model_for(plant=True).opt.iterations == 100
    assert load_settings(path).sampling.num_samples == 8  # [planner] still reads around it


def test_without_options_the_planning_model_is_the_plant_model():
    task = make_task(CARTPOLE, horizon=4)
    assert task.planning_options == {}
    assert task.planning_mj_model is task.mj_model
    assert task.mjx_model_for() is task.mjx_model_for(plant=True)


def test_the_rollouts_step_the_planning_model():
    as_written = make_task(CARTPOLE, **NEAR_LIMIT)
    idle = make_task(CARTPOLE, planning_model=IDLE_SOLVER, **NEAR_LIMIT)
    push = np.full((2, 6, 1), 3.0, np.float32)
    held = np.asarray(make_rollout(as_written)(push).qpos)[..., 0]
    free = np.asarray(make_rollout(idle)(push).qpos)[..., 0]
    assert held.max() < 1.6  # the limit (1.5 m) holds, with the soft constraint's give
    assert free.max() > 3.0  # no constraint force: the cart runs off its rail


def test_the_plants_step_the_mjcf_as_written():
    task = make_task(CARTPOLE, planning_model=IDLE_SOLVER, **NEAR_LIMIT)
    planner = Planner(task, load_settings("cartpole_swingup").replace(num_samples=8))
    assert float(_plant_model(planner).opt.tolerance) == pytest.approx(1e-8)
    config = MpcConfig(max_steps=6, goal_tolerance=1e-9, goal_coordinates=[0])
    result = run_mpc(planner, config, seed=0)
    assert np.asarray(result.qpos)[:, 0].max() < 1.6


@pytest.mark.parametrize(
    ("table", "fragments"),
    [
        ({"iteration": 3}, ["unknown key 'iteration' in [planner.model]", "ls_iterations"]),
        ({"iterations": 0}, ["[planner.model] iterations must be an integer >= 1, got 0"]),
        ({"ls_iterations": 2.5}, ["ls_iterations must be an integer >= 1"]),
        ({"solver": "pgs"}, ["solver must be one of ['newton', 'cg']", "'pgs'"]),
        ({"ls_tolerance": 0}, ["ls_tolerance must be a finite number > 0"]),
        ({"tolerance": float("nan")}, ["tolerance must be a finite number >= 0"]),
        ("fast", ["[planner.model] must be a table of solver options"]),
    ],
)
def test_bad_tables_are_one_line_errors(table, fragments):
    with pytest.raises(TaskError) as info:
        make_task(CARTPOLE, horizon=4, planning_model=table)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message
