"""Traced programs kept between runs of the command (``mjx_mppi.cli._programs``): stored once,
read back, the same plans, a new key for anything that changes the program."""

import numpy as np
import pytest

from mjx_mppi import Planner, load_settings, load_task
from mjx_mppi.cli import _programs as programs


@pytest.fixture(scope="module")
def task_and_settings(point_mass_file):
    return load_task(point_mass_file), load_settings(point_mass_file)


def _episode(planner, steps=3):
    """A few MPC steps from the task's start: the controls of each."""
    state = planner.init(seed=7)
    q, v = np.asarray(state.qpos0), np.asarray(state.qvel0)
    out = []
    for k in range(steps):
        controls, state, _ = planner.step(state, q + 0.01 * k, v)
        out.append(np.asarray(controls))
    return np.stack(out)


def _args(planner):
    state = planner.init()
    return (state, np.asarray(state.qpos0), np.asarray(state.qvel0))


def test_a_stored_step_is_read_back_and_plans_bit_for_bit_as_the_traced_one(
    task_and_settings, tmp_path, capsys
):
    task, settings = task_and_settings
    fields = {"task_sha256": "a", "planner": {"num_samples": 16}}
    first = Planner(task, settings)
    assert programs.use_stored_program(first, "step", _args(first), fields, tmp_path) == "stored"
    (stored,) = tmp_path.glob("*.jax")
    second = Planner(task, settings)
    assert programs.use_stored_program(second, "step", _args(second), fields, tmp_path) == "read"
    assert isinstance(second.step._jitted, programs.ExportedCall)
    plain = _episode(Planner(task, settings))
    np.testing.assert_array_equal(_episode(first), plain)
    np.testing.assert_array_equal(_episode(second), plain)
    # Other options are another program: another key, another file.
    other = Planner(task, settings.replace(num_samples=32))
    fields_other = {**fields, "planner": {"num_samples": 32}}
    assert programs.use_stored_program(other, "step", _args(other), fields_other, tmp_path) == (
        "stored"
    )
    assert len(list(tmp_path.glob("*.jax"))) == 2
    # A damaged file is said to be unusable and replaced, never fatal.
    stored.write_bytes(b"not a program")
    third = Planner(task, settings)
    assert programs.use_stored_program(third, "step", _args(third), fields, tmp_path) == "stored"
    assert "unusable" in capsys.readouterr().err
    np.testing.assert_array_equal(_episode(third), plain)


def test_the_key_covers_the_configuration_the_arguments_and_the_model(task_and_settings):
    task, settings = task_and_settings
    planner = Planner(task, settings)
    args = _args(planner)
    key = programs.program_key("step", planner, args, {"a": 1})
    assert key == programs.program_key("step", planner, args, {"a": 1})
    assert key != programs.program_key("step", planner, args, {"a": 2})
    assert key != programs.program_key("replan", planner, args, {"a": 1})
    longer = (args[0], np.zeros(3, np.float32), args[2])
    assert key != programs.program_key("step", planner, longer, {"a": 1})
    # The compiled model itself (an included file or mesh changes it without the MJCF's hash).
    model = task.mj_model
    mass = float(model.body_mass[1])
    try:
        model.body_mass[1] = 2 * mass
        assert key != programs.program_key("step", planner, args, {"a": 1})
    finally:
        model.body_mass[1] = mass


def test_the_store_lives_beside_the_compilation_cache_and_turns_off_with_it(monkeypatch, tmp_path):
    monkeypatch.setenv("MJX_MPPI_COMPILATION_CACHE", str(tmp_path))
    assert programs.program_directory() == tmp_path / "programs"
    monkeypatch.setenv("MJX_MPPI_COMPILATION_CACHE", "off")
    assert programs.program_directory() is None
    assert programs.use_stored_program(None, "step", (), {}, None) == "off"


def test_a_stored_replan_called_on_its_own_outputs_compiles_nothing_more(
    task_and_settings, tmp_path, compile_counter
):
    task, settings = task_and_settings
    planner = Planner(task, settings)
    state = planner.init()
    q, v = np.asarray(state.qpos0), np.asarray(state.qvel0)
    args = (state, q, v, 0.0)
    assert programs.use_stored_program(planner, "replan", args, {}, tmp_path) == "stored"
    _, state, _ = planner.replan(state, q, v, 0.0)  # compiles the stored program once
    before = len(compile_counter)
    for shift in (1.0, 0.4, 2.5):
        _, state, _ = planner.replan(state, q, v, shift)
    assert len(compile_counter) == before, "a call on the program's own outputs compiled again"


def _fields():
    """A ``config_fields`` value of the shape the command line makes (cli._reproduce)."""
    return {
        "config": {
            "task_sha256": "t",
            "model_sha256": "m",
            "task_settings": {"horizon": 10},
            "planner": {"num_samples": 16, "seed": 0},
            "mpc": {"max_steps": 3, "plant": "mjx", "initial_mean": None},
        }
    }


class _Run:
    def __init__(self, planner, mpc_config=None):
        self.planner, self.mpc_config = planner, mpc_config


def _plan(planner):
    """What a ``plan`` command computes with the planner's programs: the chunks, the choice and
    the local curvature."""
    state = planner.init()
    for state, _ in planner.run_chunks(state, chunk=2, iterations=4):
        pass
    choice = planner.choose(state)
    return np.asarray(state.theta), np.asarray(choice[0]), float(planner.local_lipschitz(state))


def test_a_plans_programs_are_stored_at_their_first_call_and_read_back(
    task_and_settings, tmp_path, monkeypatch
):
    monkeypatch.setenv("MJX_MPPI_COMPILATION_CACHE", str(tmp_path))
    task, settings = task_and_settings
    plain = _plan(Planner(task, settings))
    first = Planner(task, settings)
    wrappers = programs.prepare_plan(_Run(first), _fields())
    assert set(wrappers) == {"optimize", "choose", "local_lipschitz"}
    for got, want in zip(_plan(first), plain, strict=True):
        np.testing.assert_array_equal(got, want)
    assert {k: w.outcomes for k, w in wrappers.items()} == {
        "optimize": ["stored"],
        "choose": ["stored"],
        "local_lipschitz": ["stored"],
    }
    second = Planner(task, settings)
    wrappers = programs.prepare_plan(_Run(second), _fields())
    for got, want in zip(_plan(second), plain, strict=True):
        np.testing.assert_array_equal(got, want)
    assert all(w.outcomes == ["read"] for w in wrappers.values())
    # Another static value (a longer chunk) is another program, not a wrong one.
    state = second.init()
    second.optimize(state, 3)
    assert wrappers["optimize"].outcomes == ["read", "stored"]


def test_the_mjx_plants_episode_is_stored_and_read_back(task_and_settings, tmp_path, monkeypatch):
    from mjx_mppi import MpcConfig, run_mpc

    monkeypatch.setenv("MJX_MPPI_COMPILATION_CACHE", str(tmp_path))
    task, settings = task_and_settings
    config = MpcConfig(plant="mjx", max_steps=3, goal_tolerance=1e-6)
    plain = run_mpc(Planner(task, settings), config)
    outcomes = []
    for _ in range(2):
        planner = Planner(task, settings)
        outcomes.append(programs.prepare_mjx_episode(_Run(planner, config), _fields()))
        episode = run_mpc(planner, config)
        np.testing.assert_array_equal(episode.qpos, plain.qpos)
        np.testing.assert_array_equal(episode.controls, plain.controls)
        assert episode.compile_time < 0.5 * plain.compile_time  # compiled before run_mpc
    assert outcomes == ["episode: stored", "episode: read"]


def test_the_key_of_an_mjx_data_argument_holds_no_object_address(task_and_settings):
    from mjx_mppi.mpc import _mjx_plant

    task, settings = task_and_settings
    planner = Planner(task, settings)
    state, plant = _mjx_plant.episode_inputs(planner, settings.mpc)
    assert " at 0x" not in programs._signature((state, plant))
