"""Every public call of the planner checks its arguments on the host before anything is traced.

A table of bad arguments per call: each raises one ``ConfigError`` line naming the argument,
what was expected and what was given, and nothing compiles. The states and the planners are
made (and compiled) before the counting starts.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mjx_mppi import ConfigError, MpcConfig, Planner, Settings, load_task, run_mpc


@pytest.fixture(scope="module")
def calls():
    """Two planners of two tasks (the double integrator: nq = nv = nu = 1, T = 10; the Dubins
    car: nq = nv = 3, T = 20) and a state of each."""
    settings = Settings().replace(num_samples=8, iterations=1, step_size="mppi")
    di, dubins = Planner(load_task("double_integrator"), settings), None
    dubins = Planner(load_task("dubins_car"), settings)
    di_state, dubins_state = di.init(), dubins.init()
    _, info = di.optimize(di_state)
    return dict(di=di, dubins=dubins, s=di_state, other=dubins_state, info=info)


def _missing_field(state):
    return tuple(state)[:-1]


BAD_CALLS = [
    # (name, call(c), fragments)
    (
        "step: qpos of another length",
        lambda c: c["di"].step(c["s"], np.zeros(3), np.zeros(1)),
        ["qpos must be a real vector of shape (1,)", "nq = 1", "got ndarray of shape (3,)"],
    ),
    (
        "step: qpos of shape (1, 1)",
        lambda c: c["di"].step(c["s"], np.zeros((1, 1)), [0.0]),
        ["qpos must be a real vector of shape (1,)", "got ndarray of shape (1, 1)"],
    ),
    (
        "step: qvel of another length",
        lambda c: c["dubins"].step(c["other"], [0.0] * 3, [0.0]),
        ["qvel must be a real vector of shape (3,)", "nv = 3", "got a list of length 1"],
    ),
    (
        "step: NaN qpos",
        lambda c: c["di"].step(c["s"], np.array([np.nan]), np.zeros(1)),
        ["qpos is not finite (qpos[0] = nan)"],
    ),
    (
        "step: infinite qvel",
        lambda c: c["di"].step(c["s"], [0.0], [np.inf]),
        ["qvel is not finite"],
    ),
    (
        "step: a string as qpos",
        lambda c: c["di"].step(c["s"], "0", [0.0]),
        ["qpos must be a real vector", "got str"],
    ),
    (
        "step: booleans as qpos",
        lambda c: c["di"].step(c["s"], [True], [0.0]),
        ["qpos must be a real vector", "got a list of length 1"],
    ),
    (
        "step: complex qpos",
        lambda c: c["di"].step(c["s"], np.array([1j]), [0.0]),
        ["qpos must be a real vector", "complex128"],
    ),
    (
        "step: None as the state",
        lambda c: c["di"].step(None, [0.0], [0.0]),
        ["state must be a PlannerState", "got None"],
    ),
    (
        "step: a dict as the state",
        lambda c: c["di"].step({}, [0.0], [0.0]),
        ["state must be a PlannerState", "got dict"],
    ),
    (
        "step: a tuple as the state",
        lambda c: c["di"].step(_missing_field(c["s"]), [0.0], [0.0]),
        ["state must be a PlannerState", "got a tuple of length 10"],
    ),
    (
        "step: another task's state",
        lambda c: c["di"].step(c["other"], [0.0], [0.0]),
        [
            "state.theta has shape (20, 1)",
            "(task 'double_integrator') is (10, 1)",
            "belongs to another task",
        ],
    ),
    (
        "update: another task's state",
        lambda c: c["di"].update(c["other"]),
        ["state.theta has shape (20, 1)"],
    ),
    (
        "update: a NaN start state",
        lambda c: c["di"].update(c["s"]._replace(qpos0=np.array([np.nan], np.float32))),
        ["state.qpos0 is not finite"],
    ),
    (
        "update: a float64 state",
        lambda c: c["di"].update(c["s"]._replace(qpos0=np.zeros(1, np.float64))),
        ["state.qpos0 has shape (1,) float64", "float32"],
    ),
    (
        "optimize: another task's state",
        lambda c: c["dubins"].optimize(c["s"]),
        ["state.theta has shape (10, 1)"],
    ),
    (
        "optimize: zero iterations",
        lambda c: c["di"].optimize(c["s"], num_iterations=0),
        ["num_iterations must be an integer >= 1, got 0"],
    ),
    (
        "optimize: fractional iterations",
        lambda c: c["di"].optimize(c["s"], num_iterations=2.5),
        ["num_iterations must be an integer >= 1, got 2.5"],
    ),
    (
        "optimize: iterations beyond memory",
        lambda c: c["di"].optimize(c["s"], num_iterations=10**9),
        ["1000000000 iterations"],
    ),
    (
        "optimize: negative max_steps",
        lambda c: c["di"].optimize(c["s"], max_steps=-1),
        ["max_steps must be an integer >= 0, got -1"],
    ),
    ("choose: None", lambda c: c["di"].choose(None), ["state must be a PlannerState"]),
    (
        "warm_start: another task's state",
        lambda c: c["di"].warm_start(c["other"]),
        ["belongs to another task"],
    ),
    (
        "local_lipschitz: a list",
        lambda c: c["di"].local_lipschitz([1, 2]),
        ["state must be a PlannerState", "got a list of length 2"],
    ),
    (
        "with_params: another task's state",
        lambda c: c["di"].with_params(c["other"], {"qpos_target": [1.0]}),
        ["state.theta"],
    ),
    (
        "with_params: a NaN",
        lambda c: c["di"].with_params(c["s"], {"qpos_target": [np.nan]}),
        [
            "task parameter 'qpos_target' must be a finite array of shape (1,), got non-finite "
            "values [nan]"
        ],
    ),
    (
        "with_params: an unknown name",
        lambda c: c["di"].with_params(c["s"], {"goal": [1.0]}),
        ["unknown task parameter 'goal'"],
    ),
    (
        "with_params: a list",
        lambda c: c["di"].with_params(c["s"], [1.0]),
        ["params must map parameter names to arrays"],
    ),
    (
        "make_state: a (T,) mean",
        lambda c: c["di"].make_state(
            np.zeros(10), jax.random.key(0), 1.0, np.zeros(1), np.zeros(1)
        ),
        ["mean must be a real array of shape (10, 1)", "got ndarray of shape (10,)"],
    ),
    (
        "make_state: a string step",
        lambda c: c["di"].make_state(
            np.zeros((10, 1)), jax.random.key(0), "big", np.zeros(1), np.zeros(1)
        ),
        ["step_size must be a finite scalar (eta), got str"],
    ),
    (
        "make_state: a complex mean",
        lambda c: c["di"].make_state(
            np.zeros((10, 1), complex), jax.random.key(0), 1.0, np.zeros(1), np.zeros(1)
        ),
        ["mean must be a real array of shape (10, 1)", "complex128"],
    ),
    (
        "make_state: an int as the key",
        lambda c: c["di"].make_state(np.zeros((10, 1)), 0, 1.0, np.zeros(1), np.zeros(1)),
        ["key must be a PRNG key"],
    ),
    (
        "make_state: a NaN step",
        lambda c: c["di"].make_state(
            np.zeros((10, 1)), jax.random.key(0), np.nan, np.zeros(1), np.zeros(1)
        ),
        ["step_size must be a finite scalar"],
    ),
    (
        "make_state: params missing names",
        lambda c: c["di"].make_state(
            np.zeros((10, 1)), jax.random.key(0), 1.0, np.zeros(1), np.zeros(1), {"qpos_target": 1}
        ),
        ["params must be None (the task's) or a dict of every task parameter"],
    ),
    (
        "init: qvel0 of another length",
        lambda c: c["dubins"].init(qvel0=[0.0]),
        ["qvel0 must be a finite vector of 3"],
    ),
    (
        "init: a mean of another horizon",
        lambda c: c["di"].init(np.zeros((5, 1))),
        ["initial mean must be 1 finite number", "got shape (5, 1)"],
    ),
    (
        "init: a negative seed",
        lambda c: c["di"].init(seed=-1),
        ["seed must be an integer >= 0, got -1"],
    ),
    (
        "rollout: a qvel0 with NaN",
        lambda c: c["di"].rollout(np.zeros((2, 10, 1)), qvel0=[np.nan]),
        ["qvel0 must be a finite vector of 1 numbers"],
    ),
    (
        "summarize: a dict of diagnostics",
        lambda c: c["di"].summarize(c["s"], {}, 1),
        ["diagnostics must be an IterationInfo", "got dict"],
    ),
    (
        "summarize: negative iterations",
        lambda c: c["di"].summarize(c["s"], c["info"], -1),
        ["iterations must be an integer >= 0, got -1"],
    ),
    (
        "result: a PlanResult as the info",
        lambda c: c["di"].result(c["info"], c["s"]),
        ["info must be a StepInfo", "got IterationInfo"],
    ),
    (
        "run_chunks: zero chunk",
        lambda c: c["di"].run_chunks(c["s"], chunk=0),
        ["chunk must be an integer >= 1, got 0"],
    ),
    (
        "run_chunks: negative seconds",
        lambda c: c["di"].run_chunks(c["s"], seconds=-1.0),
        ["seconds must be a finite number > 0, got -1.0"],
    ),
    (
        "run_chunks: another task's state",
        lambda c: c["di"].run_chunks(c["other"]),
        ["belongs to another task"],
    ),
    (
        "plan: a state and a mean",
        lambda c: c["di"].plan(np.zeros((10, 1)), state=c["s"]),
        ["plan takes a mean and seed or a state, not both"],
    ),
    (
        "plan: another task's state",
        lambda c: c["di"].plan(state=c["other"]),
        ["state.theta has shape (20, 1)"],
    ),
    (
        "run_mpc: a string as the config",
        lambda c: run_mpc(c["di"], "fast"),
        ["config must be an MpcConfig", "got 'fast'"],
    ),
    (
        "run_mpc: a task as the planner",
        lambda c: run_mpc(c["di"].task, MpcConfig()),
        ["planner must be a Planner", "got Task"],
    ),
    (
        "run_mpc: a seed of 2^40",
        lambda c: run_mpc(c["di"], MpcConfig(), seed=2**40),
        ["seed = 1099511627776 is too large"],
    ),
    (
        "run_mpc: on_step not a function",
        lambda c: run_mpc(c["di"], MpcConfig(), on_step=3),
        ["on_step must be a function", "got int"],
    ),
]


@pytest.mark.parametrize("name, call, fragments", BAD_CALLS, ids=[c[0] for c in BAD_CALLS])
def test_a_bad_argument_of_a_public_call_raises_one_line_before_compiling(
    name, call, fragments, calls, compile_counter
):
    before = len(compile_counter)
    with pytest.raises(ConfigError) as info:
        result = call(calls)
        next(iter(result)) if name.startswith("run_chunks") else None
    message = str(info.value)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    assert len(compile_counter) == before, "refused only after compiling"


def test_good_arguments_pass_the_checks_in_every_form(calls, compile_counter):
    """Lists, integer arrays and float64 plant states are accepted (converted on the host), and
    a state passed back from step is accepted without recompiling."""
    di, state = calls["di"], calls["s"]
    controls, state, _ = di.step(state, [0.0], np.zeros(1, np.int64))
    before = len(compile_counter)
    controls, state, _ = di.step(state, np.array([0.25]), np.zeros(1, np.float64))
    assert controls.shape == (10, 1) and np.isfinite(np.asarray(controls)).all()
    assert len(compile_counter) == before
