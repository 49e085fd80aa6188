<!-- The paper's Dubins car benchmark (section 5.2) in a cluttered scene of this project's design
     (the paper does not publish its layout; docs/dubins_scene.md documents this one).

     Dynamics: x_{t+1} = x_t + [v cos th_t, v sin th_t, w_t] dt with v = 4, dt = 0.1.
     A pure-MJCF car: slide x, slide y, hinge yaw. Stiff velocity actuators make each step
     reproduce the recursion: with implicitfast the damping of a velocity actuator is integrated
     implicitly, so after one step the velocity equals the commanded one up to a relative error
     M / (M + dt kv) (1e-4 forward, 2e-5 yaw), and the position update uses the heading of the
     step's start. Measured: 5e-5 m from the recursion over 20 steps (tests/test_dubins_model.py).
     Euler goes unstable with these gains, so do not change the integrator.
     - forward: velocity along the car's heading (site x axis), held at v = 4. The zero-width
       ctrlrange "4 4" records the value; MuJoCo refuses ctrllimited="true" with a zero-width
       range, so it is left unclamped and the task file holds it in [fixed_controls].
     - lateral: velocity across the heading, held at 0 the same way: no side slip.
     - yaw_rate: the decision variable w, bounded by the paper's [-1.5 pi, 1.5 pi].
     The full control vector is therefore [4, 0, w].

     Collision: the car is a sphere and the pillars are vertical capsules, a pair with an exact
     closed-form distance (mjx_mppi/collision.py lists the pairs it accepts and computes them
     from the car's pose). Constraints are disabled, so no contact force ever acts: feasibility
     is judged from the distances, never by the simulator pushing the car out of a pillar. -->
<mujoco model="dubins_car">
  <compiler angle="radian"/>
  <option timestep="0.1" integrator="implicitfast" gravity="0 0 0">
    <flag constraint="disable"/>
  </option>

  <default>
    <default class="pillar">
      <geom type="capsule" rgba="0.55 0.55 0.6 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="3 3 8" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" pos="3 3 0" size="7 7 0.1" rgba="0.9 0.9 0.85 1"
          contype="0" conaffinity="0"/>

    <!-- Car: sphere radius 0.2 resting on the ground; start (0, 0, yaw = pi/2) is set by the
         task file. The heading marker is visual only (contype = conaffinity = 0, massless). -->
    <body name="car" pos="0 0 0.2">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="car_geom" type="sphere" size="0.2" mass="1" rgba="0.2 0.45 0.85 1"/>
      <geom name="car_heading" type="box" pos="0.2 0 0.05" size="0.1 0.03 0.03" mass="0"
            rgba="0.95 0.75 0.1 1" contype="0" conaffinity="0" group="1"/>
      <site name="car_site"/>
    </body>

    <!-- Pillars, all radius-r vertical capsules from z = 0 to z = 1; the car's sphere centre
         (z = 0.2) lies within every capsule's segment, so car-pillar distance is the planar
         |p - c| - r - 0.2. Surface gaps below 0.4 (the car's diameter) are impassable.
         Spine: a wall at x ~ 1 from y = 2.1 to 5.6, to the car's right as it starts heading +y.
         The wide corridor to its left opens toward the initial heading (route B: up, then
         around the spine's top end). -->
    <geom name="pillar_spine_0" class="pillar" fromto="0.9 2.5 0  0.9 2.5 1" size="0.4"/>
    <geom name="pillar_spine_1" class="pillar" fromto="1.0 3.4 0  1.0 3.4 1" size="0.4"/>
    <geom name="pillar_spine_2" class="pillar" fromto="1.1 4.3 0  1.1 4.3 1" size="0.4"/>
    <geom name="pillar_spine_3" class="pillar" fromto="1.2 5.2 0  1.2 5.2 1" size="0.4"/>
    <!-- Front wall: from the spine's foot down to the south-east. Its gap to pillar_spine_0
         (0.76 m between surfaces, 0.18 m clearance a side) is the narrow gap of route A, which
         needs a hard right turn at the start. -->
    <geom name="pillar_front_0" class="pillar" fromto="2.1 1.5 0  2.1 1.5 1" size="0.4"/>
    <geom name="pillar_front_1" class="pillar" fromto="2.8 0.8 0  2.8 0.8 1" size="0.4"/>
    <geom name="pillar_front_2" class="pillar" fromto="3.5 0.1 0  3.5 0.1 1" size="0.4"/>
    <!-- Clutter beyond the gap: pillar_centre sits on the straight start-goal line. -->
    <geom name="pillar_centre" class="pillar" fromto="3.3 3.3 0  3.3 3.3 1" size="0.5"/>
    <geom name="pillar_east" class="pillar" fromto="4.8 2.6 0  4.8 2.6 1" size="0.35"/>
    <geom name="pillar_west" class="pillar" fromto="-1.2 3.5 0  -1.2 3.5 1" size="0.35"/>

    <site name="goal" pos="6 6 0.2" size="0.1" rgba="0.85 0.2 0.2 1"/>
  </worldbody>

  <actuator>
    <velocity name="forward" site="car_site" gear="1 0 0 0 0 0" kv="1e5" ctrlrange="4 4"/>
    <velocity name="lateral" site="car_site" gear="0 1 0 0 0 0" kv="1e5" ctrlrange="0 0"/>
    <velocity name="yaw_rate" joint="yaw" kv="1e4"
              ctrlrange="-4.71238898038469 4.71238898038469"/>
  </actuator>
</mujoco>
