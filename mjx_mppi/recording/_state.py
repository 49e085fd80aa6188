"""What a recording draws of one state of the scene, computed on the host with C MuJoCo.

A state is a ``qpos`` (nq,) and the task's run-time parameters (``Task.params``: the mocap
poses, the targets). Forward kinematics of it (``mj_kinematics`` on this module's own
``MjData``) gives every body's world pose, the world positions of the traced sites and bodies
(``Task.trace``: what the cost names, the end effector among them) and the goal points: the
target of each site/body cost term (a fixed point, a mocap body, or another site/body as it
moves) and, for the quadratic qpos cost, the task's body where the weighted coordinates are
at their target. No rerun here: ``mjx_mppi.recording._recorder`` logs what this module computes.

Every geom also gets a role, which picks its colour when the MJCF leaves it at MuJoCo's
default grey: ``world`` (static geometry), ``obstacle`` (the task's obstacle geoms),
``robot`` (every body of a kinematic tree that an actuator drives), ``object`` (other moving
bodies: a pushed ball) and ``target`` (mocap bodies).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import mujoco
import numpy as np

from mjx_mppi.tasks import _terms as terms

if TYPE_CHECKING:
    from mjx_mppi.tasks._task import Task

ROLES = ("world", "obstacle", "robot", "object", "target")

# The body each actuator transmission acts on, by transmission type (a tendon: see _actuated).
_TRANSMISSION_BODY = {
    mujoco.mjtTrn.mjTRN_JOINT: lambda m, i: m.jnt_bodyid[i],
    mujoco.mjtTrn.mjTRN_JOINTINPARENT: lambda m, i: m.jnt_bodyid[i],
    mujoco.mjtTrn.mjTRN_SLIDERCRANK: lambda m, i: m.site_bodyid[i],
    mujoco.mjtTrn.mjTRN_SITE: lambda m, i: m.site_bodyid[i],
    mujoco.mjtTrn.mjTRN_BODY: lambda m, i: i,
}


class StatePoses(NamedTuple):
    """One state as drawn: ``body_pos`` (nbody, 3) and ``body_quat`` (nbody, 4, w first) world
    poses; ``traced`` (P, 3) positions of the traced sites, then bodies; ``goals`` (G, 3)."""

    body_pos: np.ndarray
    body_quat: np.ndarray
    traced: np.ndarray
    goals: np.ndarray


def traced_names(task: Task | None) -> tuple[tuple[str, str], ...]:
    """(kind, name) of the P traced objects, sites first: the order of ``Rollout.traced_pos``."""
    if task is None:
        return ()
    return tuple(("site", n) for n in task.trace.sites) + tuple(
        ("body", n) for n in task.trace.bodies
    )


def goal_names(task: Task | None) -> tuple[str, ...]:
    """Names of the G goal points: ``<kind>/<name>`` of each site/body term, then ``qpos_target``
    when the task's quadratic cost weighs a coordinate."""
    if task is None:
        return ()
    names = tuple(f"{t.kind}/{t.name}" for t in task.terms if t.kind in ("site", "body"))
    weighed = np.any(task.qpos_weight > 0) or np.any(task.terminal_qpos_weight > 0)
    return names + (("qpos_target",) if task.custom_cost is None and weighed else ())


def moving_bodies(model: mujoco.MjModel) -> np.ndarray:
    """(nbody,) bool: the body can move (a joint between it and the world, or a mocap body)."""
    return (model.body_weldid != 0) | (model.body_mocapid >= 0)


def _actuated(model: mujoco.MjModel) -> set[int]:
    """Ids of the bodies the actuators act on (a tendon's: the bodies of its joints and sites)."""
    bodies = set()
    for actuator in range(model.nu):
        kind, target = int(model.actuator_trntype[actuator]), int(model.actuator_trnid[actuator, 0])
        if kind in _TRANSMISSION_BODY:
            bodies.add(int(_TRANSMISSION_BODY[kind](model, target)))
            continue
        for wrap in range(
            model.tendon_adr[target], model.tendon_adr[target] + model.tendon_num[target]
        ):
            if model.wrap_type[wrap] == mujoco.mjtWrap.mjWRAP_JOINT:
                bodies.add(int(model.jnt_bodyid[model.wrap_objid[wrap]]))
            elif model.wrap_type[wrap] == mujoco.mjtWrap.mjWRAP_SITE:
                bodies.add(int(model.site_bodyid[model.wrap_objid[wrap]]))
    return bodies


def geom_roles(model: mujoco.MjModel, task: Task | None) -> list[str]:
    """The role (``ROLES``) of each geom: obstacle, then target, robot, object, world."""
    obstacles = (
        set() if task is None or task.obstacles is None else set(task.obstacles.obstacle_geoms)
    )
    robot_trees = {int(model.body_rootid[b]) for b in _actuated(model) if b != 0}
    moving = moving_bodies(model)
    roles = []
    for geom in range(model.ngeom):
        body = int(model.geom_bodyid[geom])
        if geom in obstacles:
            roles.append("obstacle")
        elif model.body_mocapid[body] >= 0:
            roles.append("target")
        elif body != 0 and int(model.body_rootid[body]) in robot_trees:
            roles.append("robot")
        else:
            roles.append("object" if moving[body] else "world")
    return roles


class SceneKinematics:
    """Forward kinematics of states of one task's model, for drawing (``StatePoses``)."""

    def __init__(self, model: mujoco.MjModel, task: Task | None = None) -> None:
        """Kinematics of ``model``; ``task`` (of that model) names what is traced and the goals."""
        self.model, self.task = model, task
        self.data = mujoco.MjData(model)
        self.trace = task.trace if task is not None else terms.Trace()
        self._point_terms = (
            () if task is None else tuple(t for t in task.terms if t.kind in ("site", "body"))
        )
        self._qpos_goal = "qpos_target" in goal_names(task)

    def poses(self, qpos: np.ndarray, params=None) -> StatePoses:
        """The ``StatePoses`` of ``qpos`` (nq,) under ``params`` (name -> array; default the
        task's), the mocap bodies placed by ``params["mocap_pos"]``/``["mocap_quat"]``."""
        model, data = self.model, self.data
        params = {
            k: np.asarray(v, dtype=np.float64) for k, v in (params or self._defaults()).items()
        }
        data.qpos[:] = qpos
        if model.nmocap and "mocap_pos" in params:
            data.mocap_pos[:], data.mocap_quat[:] = params["mocap_pos"], params["mocap_quat"]
        mujoco.mj_kinematics(model, data)
        observed = terms.observe(model, self.trace, data)
        # Copies: observe returns views of data, which the qpos goal's pass below reuses.
        traced = [observed["site_xpos"][n] for n in self.trace.sites] + [
            observed["xpos"][n] for n in self.trace.bodies
        ]
        goals = [
            np.broadcast_to(terms.point_target(t, observed, params), (3,))
            for t in self._point_terms
        ]
        pose = StatePoses(
            body_pos=data.xpos.copy(),
            body_quat=data.xquat.copy(),
            traced=np.array(traced, dtype=np.float64).reshape(-1, 3),
            goals=np.array(goals, dtype=np.float64).reshape(-1, 3),
        )
        if self._qpos_goal:
            pose = pose._replace(
                goals=np.vstack([pose.goals, self._qpos_goal_position(qpos, params)])
            )
        return pose

    def traced_path(self, qpos: np.ndarray, params=None) -> np.ndarray:
        """(S, P, 3) traced positions along the states ``qpos`` (S, nq)."""
        return np.stack([self.poses(q, params).traced for q in np.asarray(qpos)])

    def _defaults(self) -> dict:
        """The task's default run-time parameters (none without a task)."""
        return dict(self.task.params) if self.task is not None else {}

    def _qpos_goal_position(self, qpos: np.ndarray, params) -> np.ndarray:
        """The task's body where the qpos cost's weighted coordinates are at their target and
        the others at ``qpos`` (a second kinematics pass; leaves ``data`` at that state)."""
        weighed = (params["qpos_weight"] > 0) | (params["terminal_qpos_weight"] > 0)
        self.data.qpos[:] = np.where(weighed, params["qpos_target"], qpos)
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.xpos[self.task.body_id].copy()
