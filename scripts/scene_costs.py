"""Costs, goal tests and obstacle distances of the scenes arm_reach, cartpole_swingup and pusher.

The task-file schema these scenes were tuned with had quadratic qpos/qvel/control terms only,
so the fingertip-to-target term of the arm and the pusher's body-to-body terms are written
here as Python costs of a ``Trajectory`` (qpos (T+1, nq), qvel (T+1, nv), controls (T, nu),
body_pos (T+1, 3)). Each term is one the task file's named terms now express (issue 14):
docs/scenes/README.md gives them in that form, checked equal to these costs.

Hard obstacles with contacts on: when these scenes were tuned ``mjx_mppi.tasks._collision`` refused
an
obstacle scene unless constraints were disabled, which would have dropped the table, the joint
limits and the pushing contacts. So these costs return +inf for a trajectory in which a robot
geom penetrates an obstacle (the rollout then marks the sample infeasible: weight exactly 0, as
the library's own obstacles do), with the signed distance computed here in closed form from qpos:
- arm: each link capsule (a segment in the x-z plane) against each rod (a disc in that plane;
  the rods lie along y and span the arm's plane), the exact capsule-capsule distance;
- pusher: the pusher sphere and the ball against the post's circle in the floor plane (both
  centres lie within the height of the post's segment, so the planar distance is exact).
The scripts measure the executed paths' clearances independently with C MuJoCo's
``mj_geomDistance`` (``clearance``). Geometry is read from the compiled model, not repeated.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import mujoco
import numpy as np

# Per-scene cost weights (per term; running terms sum over states 1..T, controls over 0..T-1).
ARM = dict(tip_weight=1e4, tip_terminal_weight=1e4, qvel_weight=1.0, control_weight=1.0)
PUSHER = dict(object_weight=1e4, object_terminal_weight=1e4, pusher_weight=1e3, control_weight=10.0)


def _point_segment(p, a, b):
    """Distance from points p (..., 2) to segments a-b (..., 2)."""
    ab = b - a
    s = jnp.clip(jnp.sum((p - a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    return jnp.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


# -- arm_reach ---------------------------------------------------------------------------------


def arm_geometry(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Shoulder (x, z), link lengths (3,), link radii (3,), rod centres (R, 2) (x, z), rod radii
    (R,), target (x, z); checks the chain is planar in x-z with hinge axes along -y."""
    links = ["upper_arm", "forearm", "hand"]
    child = ["forearm", "hand", "fingertip"]
    for name in ("shoulder", "elbow", "wrist"):
        if not np.allclose(model.jnt_axis[model.joint(name).id], [0, -1, 0]):
            raise ValueError(f"arm joint {name!r} must turn about -y for the planar FK")
    shoulder = model.body("upper_arm").pos[[0, 2]]
    lengths = np.array([model.body(c).pos[0] for c in child])
    radii = np.array([model.geom_size[model.geom(n).id, 0] for n in links])
    rods = [g for g in range(model.ngeom) if model.geom(g).name.startswith("obstacle_")]
    centres = np.array([model.geom_pos[g][[0, 2]] for g in rods])
    rod_radii = np.array([model.geom_size[g, 0] for g in rods])
    target = model.body("target").pos[[0, 2]]
    return dict(
        shoulder=shoulder,
        lengths=lengths,
        radii=radii,
        rods=centres,
        rod_radii=rod_radii,
        target=target,
    )


def arm_joints(geometry, qpos):
    """Joint and tip positions (..., 4, 2) in (x, z) for hinge angles qpos (..., 3)."""
    angles = jnp.cumsum(qpos, axis=-1)
    steps = geometry["lengths"][:, None] * jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)
    points = jnp.cumsum(
        jnp.concatenate([jnp.zeros_like(steps[..., :1, :]), steps], axis=-2), axis=-2
    )
    return points + geometry["shoulder"]


def arm_clearance(geometry, qpos):
    """Smallest link-rod signed distance (...,) for qpos (..., 3) (exact capsule-capsule)."""
    joints = arm_joints(geometry, qpos)[..., None, :, :]  # (..., 1, 4, 2)
    rods = jnp.asarray(geometry["rods"])[:, None, :]  # (R, 1, 2)
    d = _point_segment(rods, joints[..., :-1, :], joints[..., 1:, :])  # (..., R, 3)
    d = d - geometry["radii"] - geometry["rod_radii"][:, None]
    return jnp.min(d, axis=(-1, -2))


def arm_cost(geometry, weights=ARM):
    """The arm's cost of a ``Trajectory``: fingertip to target (running and terminal), joint
    velocities, controls; +inf if any state 1..T puts a link into a rod."""

    def cost(traj):
        tip = arm_joints(geometry, traj.qpos[1:])[:, -1, :]
        error = jnp.sum((tip - geometry["target"]) ** 2, -1)
        total = (
            weights["tip_weight"] * jnp.sum(error)
            + weights["tip_terminal_weight"] * error[-1]
            + weights["qvel_weight"] * jnp.sum(traj.qvel[1:] ** 2)
            + weights["control_weight"] * jnp.sum(traj.controls**2)
        )
        hit = jnp.min(arm_clearance(geometry, traj.qpos[1:])) < 0.0
        return jnp.where(hit, jnp.inf, total)

    return cost


def arm_goal_error(geometry, qpos) -> float:
    """Fingertip-to-target distance (m) at qpos (3,)."""
    tip = np.asarray(arm_joints(geometry, jnp.asarray(qpos))[-1])
    return float(np.linalg.norm(tip - geometry["target"]))


# -- pusher ------------------------------------------------------------------------------------


def pusher_geometry(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Pusher start offset (x, y) and radius, ball radius, post centre and radius, goal centre
    and radius (the goal site's cylinder radius), in the floor plane; checks the geom types."""
    kinds = {name: model.geom_type[model.geom(name).id] for name in ("pusher", "object", "post")}
    G = mujoco.mjtGeom
    if (kinds["pusher"], kinds["object"], kinds["post"]) != (
        G.mjGEOM_SPHERE,
        G.mjGEOM_SPHERE,
        G.mjGEOM_CAPSULE,
    ):
        raise ValueError(
            "pusher: the planar distances need a sphere pusher, a sphere object and a capsule post"
        )
    return dict(
        pusher_offset=model.body("pusher").pos[:2].copy(),
        pusher_radius=float(model.geom_size[model.geom("pusher").id, 0]),
        object_radius=float(model.geom_size[model.geom("object").id, 0]),
        post=model.geom_pos[model.geom("post").id][:2].copy(),
        post_radius=float(model.geom_size[model.geom("post").id, 0]),
        goal=model.site_pos[model.site("goal").id][:2].copy(),
        goal_radius=float(model.site_size[model.site("goal").id, 0]),
    )


def pusher_clearance(geometry, qpos):
    """Smallest post distance (...,) of the pusher and the ball for qpos (..., 9)."""
    post = jnp.asarray(geometry["post"])
    pusher = qpos[..., 0:2] + geometry["pusher_offset"]
    d_pusher = jnp.linalg.norm(pusher - post, axis=-1) - geometry["pusher_radius"]
    d_ball = jnp.linalg.norm(qpos[..., 2:4] - post, axis=-1) - geometry["object_radius"]
    return jnp.minimum(d_pusher, d_ball) - geometry["post_radius"]


def pusher_cost(geometry, weights=PUSHER):
    """The pusher's cost: ball centre to goal (running and terminal), pusher to ball, controls;
    +inf if the pusher or the ball touches the post in any state 1..T."""

    def cost(traj):
        obj = traj.qpos[1:, 2:4]
        pusher = traj.qpos[1:, 0:2] + geometry["pusher_offset"]
        error = jnp.sum((obj - geometry["goal"]) ** 2, -1)
        total = (
            weights["object_weight"] * jnp.sum(error)
            + weights["object_terminal_weight"] * error[-1]
            + weights["pusher_weight"] * jnp.sum((pusher - obj) ** 2)
            + weights["control_weight"] * jnp.sum(traj.controls**2)
        )
        hit = jnp.min(pusher_clearance(geometry, traj.qpos[1:])) < 0.0
        return jnp.where(hit, jnp.inf, total)

    return cost


def pusher_goal_error(geometry, qpos) -> float:
    """Ball-centre-to-goal distance (m) in the floor plane at qpos (9,)."""
    return float(np.linalg.norm(np.asarray(qpos[2:4]) - geometry["goal"]))


# -- cartpole_swingup --------------------------------------------------------------------------


def cartpole_goal_error(qpos) -> float:
    """|hinge - pi| (rad): the task file's quadratic cost, not an angle modulo 2 pi."""
    return float(abs(qpos[1] - math.pi))


# -- host measurements -------------------------------------------------------------------------


def clearance(
    model: mujoco.MjModel, data: mujoco.MjData, robot: list[str], obstacles: list[str]
) -> float:
    """Smallest C MuJoCo ``mj_geomDistance`` between the named robot and obstacle geoms at the
    kinematics in ``data`` (an independent check of the closed forms above)."""
    return min(
        mujoco.mj_geomDistance(model, data, model.geom(r).id, model.geom(o).id, 1.0, None)
        for r in robot
        for o in obstacles
    )
