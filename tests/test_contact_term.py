"""The soft contact term: ``[[cost.contact]]``, ``w sum_{t=1..T} q_t`` with q_t the normal
force, the number or the penetration depth of the contacts between two geom groups at state t,
from MJX's contact arrays in the rollout; checked against C MuJoCo's contact list and
``mj_contactForce`` along the same states."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjx_mppi import HyperparameterError, TaskError, make_task
from mjx_mppi.mpc._episode import executed_trajectory
from mjx_mppi.sim import make_rollout
from mjx_mppi.tasks import _terms as terms
from mjx_mppi.tasks import models_dir

PUSHER = models_dir() / "pusher.xml"
START = [0.09, -0.07, 0.0, 0.0, 0.0394, 1.0, 0.0, 0.0, 0.0]  # pusher 3 cm from the ball
T = 15


def _task(contacts=None):
    return make_task(PUSHER, horizon=T, qpos0=START, control_bounds="clip", contacts=contacts)


def _controls():
    """Two pushes of the pusher (from (-0.16, 0.13)) into the ball at the origin."""
    controls = np.zeros((2, T, 2), np.float32)
    controls[0, :, 0], controls[0, :, 1] = 3.0, -2.4
    controls[1, :, 0], controls[1, :, 1] = 2.0, -1.6
    return controls


@pytest.mark.parametrize("quantity", ["force", "count", "depth"])
def test_the_term_is_its_weight_times_c_mujocos_contacts_along_the_rollout(quantity):
    term = {"name": "push", "geoms": ["pusher"], "others": ["object"], "quantity": quantity}
    plain, soft = _task(), _task([{**term, "weight": 3.0}])
    controls = _controls()
    a, b = make_rollout(plain)(controls), make_rollout(soft)(controls)
    np.testing.assert_allclose(np.asarray(a.qpos), np.asarray(b.qpos), atol=1e-4)  # same motion
    for i in range(2):
        traj = executed_trajectory(
            soft, np.asarray(b.qpos[i]), np.asarray(b.qvel[i]), controls[i], b.body_pos[i], {}
        )
        host = np.asarray(traj.contact["push"], np.float64)
        assert (host[1:] > 0).sum() >= 2 and (host[1:] == 0).any()  # touches, and not always
        expected = 3.0 * host[1:].sum()
        tolerance = {"force": 2e-2, "count": 0.0, "depth": 1e-3}[quantity]
        np.testing.assert_allclose(
            float(b.cost[i] - a.cost[i]), expected, rtol=tolerance, atol=1e-4
        )


def test_without_a_second_group_every_other_geom_counts():
    # The ball rests on the floor (one contact) and the pusher reaches it (another).
    ball_any = {"name": "ball", "geoms": ["object"], "quantity": "count"}
    ball_pusher = {**ball_any, "name": "hits", "others": ["pusher"]}
    task = _task([ball_any, ball_pusher])
    rollout = make_rollout(task)(_controls())
    traj = executed_trajectory(
        task,
        np.asarray(rollout.qpos[0]),
        np.asarray(rollout.qvel[0]),
        _controls()[0],
        rollout.body_pos[0],
        {},
    )
    everything, pusher = np.asarray(traj.contact["ball"]), np.asarray(traj.contact["hits"])
    assert everything[0] >= 1 and pusher[0] == 0  # at the start: the floor only
    assert pusher.max() >= 1 and (everything >= pusher).all() and (everything > pusher).any()


def test_the_weight_is_a_run_time_parameter_and_warp_is_refused():
    task = _task([{"name": "push", "geoms": ["pusher"], "others": ["object"], "weight": 2.5}])
    assert task.params["contact.push.weight"] == 2.5
    (term,) = [t for t in task.terms if t.kind == "contact"]
    assert term.quantity == "force" and task.trace.contacts == (term,)
    with pytest.raises(HyperparameterError, match=r"\[\[cost.contact\]\] reads MJX-JAX's"):
        make_rollout(task, "warp")


@pytest.mark.parametrize(
    "entry, match",
    [
        (dict(geoms=["pusher"], others=["floor"]), r"no contact can occur between its geoms"),
        (dict(geoms=["nowhere"]), r"no geom named 'nowhere'"),
        (dict(geoms=["pusher"], quantity="impulse"), r"quantity must be one of \['force'"),
        (dict(geoms=["pusher"], weight=-1), r"weight has negative entries"),
        (dict(geoms=["pusher"], margin=0.1), r"unknown key 'margin'"),
    ],
)
def test_a_bad_contact_term_is_refused_with_the_fix(entry, match):
    with pytest.raises(TaskError, match=match):
        _task([{"name": "push", **entry}])


def test_contacts_switched_off_leave_nothing_to_penalise():
    model = mujoco.MjModel.from_xml_path(str(PUSHER))
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    with pytest.raises(TaskError, match="no contact can occur"):
        make_task(model, horizon=4, contacts=[{"name": "p", "geoms": ["pusher"]}])


def test_the_mjx_and_c_quantities_agree_at_one_touching_state():
    from mjx_mppi._mjx import import_mjx

    mjx = import_mjx()
    task = _task([{"name": "p", "geoms": ["pusher"], "others": ["object"]}])
    (term,) = task.trace.contacts
    model, data = task.mj_model, mujoco.MjData(task.mj_model)
    data.qpos[:] = START
    data.qpos[:2] = [0.16 - 0.06, -0.13]  # the pusher at (-0.06, 0): 5 mm into the ball
    mujoco.mj_forward(model, data)
    mx = mjx.put_model(model)
    dx = mjx.forward(mx, mjx.put_data(model, data))
    for quantity in ("force", "count", "depth"):
        t = term._replace(quantity=quantity)
        host = terms.contact_quantity(model, t, data)
        device = float(terms.contact_quantity(model, t, dx))
        assert host > 0
        np.testing.assert_allclose(device, host, rtol=2e-2)
