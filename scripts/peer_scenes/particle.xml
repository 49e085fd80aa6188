<!-- A planar point mass following a mocap target, for scripts/peer_scenes.py (issue 28),
     written from the description of a public MJX planner's scene: two slide joints, two
     motors with ctrlrange [-1, 1], timestep 0.01 s; the target is a mocap body the script
     moves at MPC step 100. -->
<mujoco model="particle_peer">
  <option timestep="0.01"/>
  <worldbody>
    <body name="target" mocap="true" pos="0.1 0.1 0">
      <geom name="target" type="sphere" size="0.01" contype="0" conaffinity="0" rgba="0 1 0 0.5"/>
    </body>
    <body name="pointmass">
      <joint name="x" type="slide" axis="1 0 0" damping="0.1"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.1"/>
      <geom name="pointmass" type="sphere" size="0.01" mass="0.1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="ux" joint="x" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="uy" joint="y" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
