<!-- The paper's LQR benchmark (section 5.1): x_{t+1} = [[1,1],[0,1]] x_t + [0.5, 1] u_t.
     One slide joint with unit mass and a unit-gear motor. timestep=1 with RK4 integrates the
     constant-force double integrator exactly (x += v + u/2, v += u); Euler and implicitfast
     do not, so do not change the integrator. -->
<mujoco model="double_integrator">
  <compiler angle="radian"/>
  <option timestep="1" integrator="RK4" gravity="0 0 0">
    <flag contact="disable" constraint="disable"/>
  </option>
  <worldbody>
    <geom name="rail" type="capsule" fromto="-5 0 0 5 0 0" size="0.02" rgba="0.6 0.6 0.6 1"
          contype="0" conaffinity="0"/>
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0" damping="0" armature="0" limited="false"/>
      <geom name="block" type="sphere" size="0.2" mass="1" rgba="0.2 0.5 0.9 1"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="u" joint="x" gear="1" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
