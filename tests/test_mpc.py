"""Receding-horizon MPC: warm start, the two plants agree, goal and no-feasible-plan stops."""

import numpy as np
import pytest

from mjx_mppi import (
    HyperparameterError,
    MpcConfig,
    Planner,
    load_settings,
    load_task,
    run_mpc,
)
from mjx_mppi.tasks import models_dir


def _dubins_planner(task):
    """N = 64, K = 2 on a Dubins task: every planner of this file compiles the same programs
    (shared through the session's compilation cache, tests/conftest.py)."""
    return Planner(task, load_settings(task.source, num_samples=64, iterations=2, seed=1))


# The episode every test of the Dubins planner runs (one compiled MJX episode, config as key).
EPISODE = dict(max_steps=6, goal_tolerance=0.1)


@pytest.fixture(scope="module")
def dubins_planner():
    return _dubins_planner(load_task("dubins_car"))


def test_warm_start_shifts_the_mean_and_forgets_the_best_plan(small_planner):
    mean = np.arange(10, dtype=np.float64).reshape(10, 1) / 10
    state = small_planner.init(mean)
    state, _ = small_planner.update(state)
    shifted = small_planner.warm_start(state)
    theta = np.asarray(state.theta)
    np.testing.assert_array_equal(np.asarray(shifted.theta)[:-1], theta[1:])
    np.testing.assert_array_equal(np.asarray(shifted.theta)[-1], theta[-1])
    assert float(shifted.best_cost) == np.inf


class _FirstEpisodes(dict):
    """The first episode on each plant of a planner that has compiled nothing yet, run when a
    test first asks for that plant's."""

    def __init__(self, planner):
        super().__init__()
        self.planner = planner

    def __missing__(self, plant):
        self[plant] = run_mpc(self.planner, MpcConfig(**EPISODE, plant=plant))
        return self[plant]


@pytest.fixture(scope="module")
def first_episodes(dubins_planner):
    return _FirstEpisodes(dubins_planner)


@pytest.mark.e2e
def test_c_mujoco_and_mjx_plants_run_the_same_episode(first_episodes):
    a, b = first_episodes["mujoco"], first_episodes["mjx"]
    assert a.steps == b.steps == 6 and a.reason == b.reason == "step limit (6) reached"
    np.testing.assert_allclose(a.qpos, b.qpos, atol=2e-3)
    np.testing.assert_allclose(a.plan_cost, b.plan_cost, rtol=1e-3)
    np.testing.assert_allclose(a.clearance, b.clearance, atol=2e-3)
    # The executed path is the first step of each chosen plan: x_1 of plan k is state k+1.
    np.testing.assert_allclose(a.plan_body_pos[:, 1, :2], a.body_pos[1:, :2], atol=1e-3)
    assert a.collisions == 0 and np.all(a.clearance >= 0)
    # Compilation is timed apart from the episode: the steps fit in the wall time, and six
    # steps of N = 64, K = 2 take far less than compiling them.
    for episode in (a, b):
        assert episode.step_time.sum() <= episode.wall_time * (1 + 1e-9) < episode.compile_time


@pytest.mark.parametrize("plant", ["mujoco", "mjx"])
def test_a_second_episode_of_a_planner_compiles_nothing_and_repeats_the_first(
    first_episodes, dubins_planner, plant, compile_counter
):
    reference = first_episodes[plant]  # compiles the plant's episode, if no test did yet
    config = MpcConfig(**EPISODE, plant=plant)
    first = run_mpc(dubins_planner, config, seed=4)
    before = len(compile_counter)
    second = run_mpc(dubins_planner, config, seed=4)
    assert len(compile_counter) == before, f"the second {plant} episode compiled again"
    # ... and reports (almost) no compile time: a warm-up step at most, against the compilation
    # that the planner's first episode on this plant reported.
    assert second.compile_time < 0.5 * reference.compile_time
    np.testing.assert_array_equal(first.qpos, second.qpos)
    np.testing.assert_array_equal(first.plan_cost, second.plan_cost)
    other = run_mpc(dubins_planner, config, seed=5)  # the seed is an input, not a constant
    assert len(compile_counter) == before and not np.array_equal(other.plan_cost, first.plan_cost)


def test_goal_reached_stops_the_loop(small_planner):
    # The double integrator regulated towards 0 from 2.5: stop once |x| <= 1.5.
    episode = run_mpc(small_planner, MpcConfig(max_steps=20, goal_tolerance=1.5))
    assert episode.success and episode.reason.startswith("goal reached")
    assert abs(episode.qpos[-1, 0]) <= 1.5 < abs(episode.qpos[-2, 0])


def test_no_feasible_plan_stops_without_applying_a_control(tmp_path):
    """The bundled task file started 0.05 m from a pillar (the car's sphere of radius 0.2 at
    y = 1.85 below the capsule of radius 0.4 at (0.9, 2.5)), heading into it: the first step
    moves 0.4 m along the start's heading whatever the control, so every sample collides and the
    loop must stop at once (a start inside the pillar is refused when the task is made). The planner
    and the episode are those of the tests above (the start state is
    an input of their programs), so nothing new is compiled when they ran first."""
    text = (models_dir() / "dubins_car.toml").read_text()
    text = text.replace('model = "dubins_car.xml"', f'model = "{models_dir() / "dubins_car.xml"}"')
    text = text.replace(
        "qpos = [0.0, 0.0, 1.5707963267948966]", "qpos = [0.9, 1.85, 1.5707963267948966]"
    )
    (tmp_path / "inside.toml").write_text(text)
    inside = load_task(tmp_path / "inside.toml")
    assert inside.obstacles is not None and np.array_equal(
        inside.qpos0, [0.9, 1.85, 1.5707963267948966]
    )
    planner = _dubins_planner(inside)
    for plant in ("mujoco", "mjx"):
        episode = run_mpc(planner, MpcConfig(**EPISODE, plant=plant))
        assert not episode.success and episode.steps == 0
        assert episode.reason.startswith("no feasible plan at MPC step 0")
        np.testing.assert_array_equal(episode.qpos, [inside.qpos0])


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(max_steps=0), "max_steps"),
        (dict(goal_tolerance=-1.0), "goal_tolerance"),
        (dict(plant="gazebo"), "plant"),
        (dict(goal_coordinates=[]), "goal_coordinates"),
    ],
)
def test_bad_mpc_options(changes, message):
    with pytest.raises(HyperparameterError, match=message):
        MpcConfig(**changes)
