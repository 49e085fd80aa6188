<!-- A planar three-link arm over a table, reaching a target around horizontal rods.

     The arm moves in the vertical x-z plane (hinge axes along y), under gravity, with joint
     limits and contacts on: its links cannot pass through the table, and the rods are solid.
     Links are capsules (0.30, 0.25, 0.15 m; 0.5, 0.4, 0.2 kg) from a shoulder 0.45 m above the
     table top (z = 0). Positive angles turn a link up (counter-clockwise seen from the camera at
     -y); all zero is the arm stretched out horizontally. The fingertip (site and body
     `fingertip`, no joint: the task's tracked body can follow it) is at the end of the last link.

     Motors: gear 8, 3, 1.5 N m, the force saturating at |ctrl| = 1 (forcerange). Holding the
     stretched arm against gravity takes 3.6, 1.1, 0.15 N m, so each joint has 2-10x that in
     reserve and can lift across the workspace in well under a second (the shoulder's inertia
     is about 0.16 kg m^2). Commands range over [-3, 3] and saturate in the motor, for the
     reason given in cartpole_swingup.xml (the planner's clipped mean drifts).

     Collisions: the arm's geoms (contype 2, conaffinity 1) touch the table and the rods
     (contype 1, conaffinity 2) but not each other; the pedestal and the target are visual only.
     Obstacles are capsules named obstacle_*: horizontal rods along y, so in the arm's plane each
     is a disc of radius 0.04 m; capsule-capsule is a pair with an exact distance in MJX.

     Timestep 0.04 s (the planner's control period) with implicitfast, which integrates the
     joint damping implicitly. MuJoCo's default refsafe clamps contact and limit time constants to
     at least two timesteps (0.08 s), which keeps the contacts stable at this step.
     Solver: Newton with iterations=6, ls_iterations=10. MJX runs the batch's solver loop until
     the slowest sample converges, so the default (100) costs several times more per step in
     contact. Measured in C MuJoCo over 50 steps of the arm thrown onto rods and table: 6
     iterations reproduce the converged (100) path exactly, 4 differ by 0.1 rad, 2 by 4 rad.
     C MuJoCo runs the same options as MJX (scripts/tune_scenes.py check compares them). -->
<mujoco model="arm_reach">
  <compiler angle="radian"/>
  <option timestep="0.04" integrator="implicitfast" iterations="6" ls_iterations="10"/>

  <visual>
    <global offwidth="800" offheight="600"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.6 0.75" rgb2="0.05 0.05 0.1" width="256"
             height="256"/>
  </asset>

  <default>
    <joint type="hinge" axis="0 -1 0" limited="true" damping="0.5" armature="0.01"/>
    <geom contype="2" conaffinity="1" friction="0.5" rgba="0.2 0.45 0.85 1"/>
    <default class="obstacle">
      <geom type="capsule" size="0.04" contype="1" conaffinity="2" rgba="0.55 0.55 0.6 1"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.3 -1.5 2" dir="0 0.6 -1" directional="true"/>
    <camera name="side" pos="0.3 -1.45 0.35" xyaxes="1 0 0 0 0 1"/>
    <!-- The table top is a plane (infinite for collisions, drawn 1.2 x 0.6 m): capsule-plane is
         MJX's cheapest contact pair. The slab under it is only drawn. -->
    <geom name="table" type="plane" pos="0.3 0 0" size="0.6 0.3 0.02" contype="1" conaffinity="2"
          rgba="0.75 0.6 0.45 1"/>
    <geom name="table_slab" class="visual" type="box" pos="0.3 0 -0.021" size="0.6 0.3 0.02"
          rgba="0.6 0.45 0.3 1"/>
    <geom name="pedestal" class="visual" type="cylinder" fromto="0 0 0  0 0 0.42" size="0.04"
          rgba="0.4 0.4 0.4 1"/>

    <body name="upper_arm" pos="0 0 0.45">
      <joint name="shoulder" range="-0.6 2.6"/>
      <geom name="upper_arm" type="capsule" fromto="0 0 0  0.3 0 0" size="0.025" mass="0.5"/>
      <body name="forearm" pos="0.3 0 0">
        <joint name="elbow" range="-2.6 2.6"/>
        <geom name="forearm" type="capsule" fromto="0 0 0  0.25 0 0" size="0.02" mass="0.4"/>
        <body name="hand" pos="0.25 0 0">
          <joint name="wrist" range="-2.0 2.0"/>
          <geom name="hand" type="capsule" fromto="0 0 0  0.15 0 0" size="0.015" mass="0.2"/>
          <body name="fingertip" pos="0.15 0 0">
            <site name="fingertip" size="0.02" rgba="0.95 0.75 0.1 1"/>
          </body>
        </body>
      </body>
    </body>

    <!-- The goal: move it at run time through data.mocap_pos (the task's mocap = "target"). -->
    <body name="target" mocap="true" pos="0.5 0 0.1">
      <site name="target" size="0.025" rgba="0.85 0.2 0.2 0.8"/>
    </body>

    <geom name="obstacle_high" class="obstacle" fromto="0.48 -0.15 0.30  0.48 0.15 0.30"/>
    <geom name="obstacle_low" class="obstacle" fromto="0.22 -0.15 0.12  0.22 0.15 0.12"/>
  </worldbody>

  <actuator>
    <motor name="shoulder" joint="shoulder" gear="8" ctrllimited="true" ctrlrange="-3 3" forcelimited="true"
           forcerange="-1 1"/>
    <motor name="elbow" joint="elbow" gear="3" ctrllimited="true" ctrlrange="-3 3" forcelimited="true"
           forcerange="-1 1"/>
    <motor name="wrist" joint="wrist" gear="1.5" ctrllimited="true" ctrlrange="-3 3" forcelimited="true"
           forcerange="-1 1"/>
  </actuator>
</mujoco>
