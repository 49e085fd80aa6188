<!-- A three-link planar arm reaching for a mocap target beside a pillar: the scene of the README's
     recording screenshot (scripts/screenshot_recording.sh). Geoms keep MuJoCo's default grey, so
     the recording colours them by role: robot, obstacle, world, target. -->
<mujoco model="reacher">
  <option timestep="0.02"/>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1.2 1.2 0.1" pos="0 0 -0.1"/>
    <geom name="base" type="cylinder" size="0.06 0.04" pos="0 0 -0.06" contype="0" conaffinity="0"/>
    <geom name="pillar" type="capsule" size="0.06" fromto="-0.35 0.4 -0.1 -0.35 0.4 0.2"/>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 0 1" damping="0.05"/>
      <geom name="upper_link" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.4"/>
      <body name="middle" pos="0.3 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" damping="0.05" range="-2.6 2.6"/>
        <geom name="middle_link" type="capsule" fromto="0 0 0 0.25 0 0" size="0.025" mass="0.3"/>
        <body name="lower" pos="0.25 0 0">
          <joint name="wrist" type="hinge" axis="0 0 1" damping="0.05" range="-2.6 2.6"/>
          <geom name="lower_link" type="capsule" fromto="0 0 0 0.2 0 0" size="0.02" mass="0.2"/>
          <site name="fingertip" pos="0.2 0 0" size="0.015"/>
        </body>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.15 0.62 0">
      <geom name="target" type="sphere" size="0.04" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder" ctrlrange="-1.5 1.5"/>
    <motor name="elbow" joint="elbow" ctrlrange="-1.5 1.5"/>
    <motor name="wrist" joint="wrist" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
