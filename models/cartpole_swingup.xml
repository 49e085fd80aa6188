<!-- Cartpole swing-up: a cart on a limited rail, a pole hinged to it, one force on the cart.

     Masses and lengths are the classic ones (dm_control's cartpole): cart 1 kg, pole 0.1 kg and
     1 m long. hinge = 0 is the pole hanging down (its rest), hinge = pi is upright; the goal.
     The motor's gear 10 with its force saturating at |ctrl| = 1 (forcerange) is a cart force of
     at most 10 N, too little to lift the pole in one push: the swing-up needs two or three
     swings. The command range is wider, [-3, 3]: a command beyond +-1 saturates in the motor
     (as a real drive does) instead of being clipped by the planner. Why: under the planner's
     controls = "clip" the cost sees the clipped control, so a sampling mean beyond the range
     changes nothing and drifts without bound (measured: the pusher scene's mean reached 2.25
     times its range within 100 MPC steps and stayed there); here the control cost sees the
     command and pulls it back to the saturation point.

     Timestep: the planner's control period is the model's timestep (one control per mj_step),
     so it is 0.05 s, and a horizon of T steps looks T * 0.05 s ahead. Euler at 0.05 s: the
     pole's natural frequency sqrt(g / l) ~ 3.1 rad/s gives omega * dt = 0.16, well inside
     semi-implicit Euler's stability range. No contacts (nothing touches), so MJX runs no
     collision pass; the slider's limit is a constraint and stays on. No energy flag: MJX
     refuses it (issue 14). -->
<mujoco model="cartpole_swingup">
  <compiler angle="radian"/>
  <option timestep="0.05" integrator="Euler">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="800" offheight="600"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.6 0.75" rgb2="0.05 0.05 0.1" width="256"
             height="256"/>
  </asset>

  <worldbody>
    <light pos="0 -1 4" dir="0 0.2 -1" directional="true"/>
    <camera name="front" pos="0 -4.2 1.1" xyaxes="1 0 0 0 0 1"/>
    <geom name="floor" type="plane" pos="0 0 -0.1" size="3 1 0.1" rgba="0.9 0.9 0.85 1"
          contype="0" conaffinity="0"/>
    <geom name="rail" type="capsule" fromto="-1.7 0 1  1.7 0 1" size="0.02" rgba="0.6 0.6 0.6 1"
          contype="0" conaffinity="0"/>
    <geom name="stop_left" type="box" pos="-1.7 0 1" size="0.02 0.06 0.06" rgba="0.4 0.4 0.4 1"
          contype="0" conaffinity="0"/>
    <geom name="stop_right" type="box" pos="1.7 0 1" size="0.02 0.06 0.06" rgba="0.4 0.4 0.4 1"
          contype="0" conaffinity="0"/>

    <body name="cart" pos="0 0 1">
      <!-- The cart's centre may travel 1.5 m either way (its half-width 0.2 then touches the stops). -->
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-1.5 1.5" damping="0.05"/>
      <geom name="cart" type="box" size="0.2 0.15 0.1" mass="1" rgba="0.2 0.45 0.85 1"
            contype="0" conaffinity="0"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0" damping="0.001"/>
        <geom name="pole" type="capsule" fromto="0 0 0  0 0 -1" size="0.045" mass="0.1"
              rgba="0.95 0.6 0.1 1" contype="0" conaffinity="0"/>
        <site name="tip" pos="0 0 -1" size="0.06" rgba="0.85 0.2 0.2 1"/>
      </body>
    </body>

    <!-- Where the tip is when the pole is upright with the cart centred (hinge = pi). -->
    <site name="upright" pos="0 0 2" size="0.04" rgba="0.2 0.7 0.3 0.6"/>
  </worldbody>

  <actuator>
    <motor name="push" joint="slider" gear="10" ctrllimited="true" ctrlrange="-3 3" forcelimited="true"
           forcerange="-1 1"/>
  </actuator>
</mujoco>
