"""A scene with contact physics on: a sphere pusher shoves free objects along a floor past a post.

Constraints and contacts are on (unlike the bundled Dubins scene). The pusher (radius 0.1, on
slide joints x and y, 0.05 m above the floor) is the task's body; the capsule post at
(0.25, 0.25) is an obstacle (its contact with the pusher is excluded, the closed-form distance
makes a sample through it infeasible); the objects rest on the floor in a row along x from
x = 0.2 (spheres and boxes alternating, the first a sphere of radius 0.1) and meet the floor,
each other, the pusher and the post as the MJCF says. The cost pulls the first object to
x = 1. ``objects=1`` is the scene of tests/test_warp.py; the benchmark uses more (contact-rich).
"""

from __future__ import annotations

import mujoco

from mjx_mppi import make_task

_OBJECT = {
    "sphere": '<body name="{name}" pos="{x} 0 0.1"><freejoint/><geom name="{name}" type="sphere" '
    'size="0.1" mass="0.2"/></body>',
    "box": '<body name="{name}" pos="{x} 0 0.08"><freejoint/><geom name="{name}" type="box" '
    'size="0.08 0.08 0.08" mass="0.2"/></body>',
}


def push_scene(objects: int = 1) -> str:
    """The MJCF of the scene with ``objects`` free objects ("ball" first, then "object_<i>")."""
    bodies = "\n    ".join(
        _OBJECT["sphere" if i % 2 == 0 else "box"].format(
            name="ball" if i == 0 else f"object_{i}", x=round(0.2 + 0.22 * i, 2)
        )
        for i in range(objects)
    )
    return f"""
<mujoco>
  <option timestep="0.02"/>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1"/>
    <geom name="post" type="capsule" size="0.05 0.2" pos="0.25 0.25 0.2"/>
    <body name="pusher" pos="0 0 0.15">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom name="pusher" type="sphere" size="0.1" mass="1"/>
    </body>
    {bodies}
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="20" ctrlrange="-1 1"/>
    <velocity name="vy" joint="y" kv="20" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


# The push scenes' planner settings (what a task file's [planner] table would hold).
PUSH_SETTINGS = {"num_samples": 1024, "sigma": 0.3}


def push_task(objects: int = 1, horizon: int = 15):
    """The task on ``push_scene(objects)``: ball to (1, 0, 0.1), weight 10; control weight 0.01;
    the post an obstacle (planned with ``PUSH_SETTINGS``: N = 1024, sigma = 0.3)."""
    model = mujoco.MjModel.from_xml_string(push_scene(objects))
    return make_task(
        model,
        horizon=horizon,
        body="pusher",
        obstacle_geoms=["post"],
        control_weight=0.01,
        bodies=[dict(name="ball", target=[1.0, 0.0, 0.1], weight=10.0)],
        name=f"push_{objects}",
        source="benchmarks.contact_scene",
    )
