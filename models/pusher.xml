<!-- A pusher on a floor moves a free ball into a goal region while avoiding a post.

     The pusher is a sphere (radius 0.025 m, 1 kg) at the ball's centre height, moved in x and y
     by two slide joints with damping 10 N s/m, each driven by a motor of gear 4 N whose force
     saturates at |ctrl| = 1 (forcerange): a first-order velocity response (time constant 0.1 s)
     with top speed 0.4 m/s. Commands range over [-3, 3] and saturate in the motor, for the
     reason given in cartpole_swingup.xml (the planner's clipped mean drifts). The pusher cannot
     leave its plane, so it never touches the floor (collision bits below). The object is a ball (radius 0.04 m, 0.2 kg) on a free joint
     with damping 0.01, friction 0.5 with the floor: the damping resists rolling (a ball on a
     carpet), so from 0.3 m/s it comes to rest within 0.01 m. A box was tried first and dropped:
     pushed by a sphere it turns unpredictably (a point contact on a face is unstable), and 20
     MJX steps of a push differed from C MuJoCo by 6-8 cm whatever the solver settings; the
     ball's push agrees within 1e-4 m (scripts/tune_scenes.py check).

     Layout (metres): the ball starts at the origin; the goal region is the disc of radius 0.05
     around (0.35, 0) (site `goal`); the post is a vertical capsule of radius 0.025 at
     (-0.075, 0.065), behind the ball and to its left. The pusher starts at (-0.16, 0.13): the
     straight line from there to the ball runs through the post's centre, and the gap between
     post and ball (0.034 m) is narrower than the pusher (0.05 m), so the pusher must go round
     the post (down its far side) to get behind the ball, then push it 0.35 m along +x.

     Collision bits: floor and post contype 1; the ball (contype 1, conaffinity 3) touches floor,
     post and pusher; the pusher (contype 2, conaffinity 0) touches the ball and the post
     (conaffinity 3) but not the floor. Pairs: sphere-plane, sphere-sphere and sphere-capsule,
     MJX's cheap ones and all with an exact distance in mjx_mppi/distance.py (a cylinder
     object cost about 2x per step on this CPU). The post is a capsule: when the scene was tuned the obstacle
     distances had no cylinder pair. Sphere-cylinder is exact now (mjx_mppi/distance.py), so it
     could become a cylinder; with the pusher and the ball as the robot its contacts are
     excluded, so MJX would not pay for a cylinder collision either.

     Timestep 0.04 s (the control period) with implicitfast (the joints' damping is integrated
     implicitly). Newton with iterations=4, ls_iterations=8: MJX
     runs the batch's solver loop until the slowest sample converges, so the default (100)
     costs several times more per step in contact; 2 iterations left the solve unconverged (a
     pushed box jumped 10 cm), 4 matched the converged solution within 1e-4 m for the ball.
     C MuJoCo runs the same options. The ball sinks 0.6 mm into the floor at rest. -->
<mujoco model="pusher">
  <compiler angle="radian"/>
  <option timestep="0.04" integrator="implicitfast" iterations="4" ls_iterations="8"/>

  <visual>
    <global offwidth="800" offheight="600"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.6 0.75" rgb2="0.05 0.05 0.1" width="256"
             height="256"/>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.85 0.85 0.8"
             rgb2="0.75 0.75 0.7"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light pos="0.15 -0.4 1.5" dir="0 0.3 -1" directional="true"/>
    <camera name="above" pos="0.1 -0.5 0.7" xyaxes="1 0 0 0 0.8 0.6"/>
    <geom name="floor" type="plane" pos="0.1 0.05 0" size="0.5 0.35 0.05" material="grid"
          friction="0.5" contype="1" conaffinity="1"/>
    <geom name="post" type="capsule" fromto="-0.075 0.065 0  -0.075 0.065 0.15" size="0.025"
          contype="1" conaffinity="3" rgba="0.55 0.55 0.6 1"/>
    <!-- The goal region: the ball's centre within 0.05 m of (0.35, 0). The site's centre is at the
         ball's centre height, so a 3-D site-to-body distance is the planar one to 1 mm. -->
    <site name="goal" type="cylinder" pos="0.35 0 0.04" size="0.05 0.04" rgba="0.2 0.7 0.3 0.35"/>

    <body name="pusher" pos="-0.16 0.13 0.04">
      <joint name="pusher_x" type="slide" axis="1 0 0" damping="10"/>
      <joint name="pusher_y" type="slide" axis="0 1 0" damping="10"/>
      <geom name="pusher" type="sphere" size="0.025" mass="1" friction="0.5" contype="2"
            conaffinity="0" rgba="0.2 0.45 0.85 1"/>
    </body>

    <body name="object" pos="0 0 0.04">
      <joint name="object" type="free" damping="0.01"/>
      <geom name="object" type="sphere" size="0.04" mass="0.2" friction="0.5" contype="1"
            conaffinity="3" rgba="0.95 0.6 0.1 1"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="pusher_x" joint="pusher_x" gear="4" ctrllimited="true" ctrlrange="-3 3" forcelimited="true"
           forcerange="-1 1"/>
    <motor name="pusher_y" joint="pusher_y" gear="4" ctrllimited="true" ctrlrange="-3 3" forcelimited="true"
           forcerange="-1 1"/>
  </actuator>
</mujoco>
