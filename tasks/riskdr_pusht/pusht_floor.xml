<!--
  Push-T with floor friction (task pusht_floor): a spherical pusher pushes a 20 cm T on a floor.

  Units SI. qpos = qvel layout (nq = nv = 6):
    0 block_x    slide  x of the block origin (the T's area centroid)   [m]
    1 block_y    slide  y of the block origin                           [m]
    2 block_yaw  hinge  yaw about the vertical axis through the origin   [rad], 0 = goal
    3 block_z    slide  vertical offset from resting on the floor        [m]
    4 pusher_x   slide  pusher x                                         [m]
    5 pusher_y   slide  pusher y                                         [m]
  ctrl (nu = 2): commanded pusher velocity (vx, vy) [m/s], velocity servos
  force = kv (u - v), |u| <= 1 m/s.

  block_z exists because floor friction needs a normal force: with the block held at a fixed
  height by its joints the floor contacts carry no normal force and so no friction
  (see docs/pusht.md). With the z slide, gravity presses the block onto the floor.

  The pusher-block pairs are frictionless (condim 1): with friction there, the pusher's
  friction also acts vertically on the (slightly hopping) block, a spurious load of up to
  ~20 % of its weight that changes the floor normal force and so the floor friction.

  Every geom has contype = conaffinity = 0: only the contacts declared in <contact> exist,
  which keeps MJX's collision work small and lets pair_friction / pair_solref set the
  effective parameters of each contact pair exactly.
-->
<mujoco model="pusht_floor">
  <compiler angle="radian" autolimits="true"/>

  <!-- timestep is overwritten by the task's make_model(timestep).
       implicitfast integrates the velocity servos' damping implicitly (stable at 10 ms).
       Newton: 6 iterations with tolerance 1e-6 reproduce a 100-iteration solve to ~1e-5 m
       at 1 ms and 10 ms (4 iterations drift by ~2 mm / 0.04 rad per second at 10 ms);
       MJX's solver loop stops early once converged. -->
  <option timestep="0.01" integrator="implicitfast" solver="Newton" cone="pyramidal"
          iterations="6" ls_iterations="8" tolerance="1e-6" gravity="0 0 -9.81"/>

  <visual>
    <quality shadowsize="1024" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.75 0.75 0.75" rgb2="0.65 0.65 0.65" mark="edge" markrgb="0.55 0.55 0.55"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 1.5" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"/>
    <camera name="top" pos="0 0 0.75" xyaxes="1 0 0 0 1 0" fovy="45"/>

    <geom name="floor" type="plane" size="0.6 0.6 0.05" material="grid"
          contype="0" conaffinity="0"/>

    <!-- goal pose (origin, yaw 0): visual only -->
    <geom name="goal_bar" type="box" size="0.1 0.025 0.0005" pos="0 0.0428571 0.0005"
          rgba="0.1 0.7 0.1 0.4" contype="0" conaffinity="0" group="2"/>
    <geom name="goal_stem" type="box" size="0.025 0.075 0.0005" pos="0 -0.0571429 0.0005"
          rgba="0.1 0.7 0.1 0.4" contype="0" conaffinity="0" group="2"/>

    <!-- T block: bar 0.20 x 0.05, stem 0.05 x 0.15, 0.02 thick; origin at the area
         centroid (bar centre y = +3/70, stem centre y = -4/70); density 500 kg/m^3. -->
    <body name="block" pos="0 0 0.01">
      <joint name="block_x" type="slide" axis="1 0 0"/>
      <joint name="block_y" type="slide" axis="0 1 0"/>
      <joint name="block_yaw" type="hinge" axis="0 0 1"/>
      <joint name="block_z" type="slide" axis="0 0 1"/>
      <geom name="bar" type="box" size="0.1 0.025 0.01" pos="0 0.0428571 0" density="500"
            rgba="0.85 0.35 0.25 1" contype="0" conaffinity="0"/>
      <!-- floor contact points: one small sphere under each box's centroid, so each floor pair
           is one sphere-plane contact instead of four box-plane corners (half the MJX cost);
           two separated points still give friction a yaw torque. Massless, not drawn. -->
      <geom name="bar_foot" type="sphere" size="0.005" pos="0 0.0428571 -0.005" mass="0"
            contype="0" conaffinity="0" group="3"/>
      <geom name="stem_foot" type="sphere" size="0.005" pos="0 -0.0571429 -0.005" mass="0"
            contype="0" conaffinity="0" group="3"/>
      <geom name="stem" type="box" size="0.025 0.075 0.01" pos="0 -0.0571429 0" density="500"
            rgba="0.85 0.35 0.25 1" contype="0" conaffinity="0"/>
    </body>

    <!-- pusher: sphere at the block's mid-height, planar slides only -->
    <body name="pusher" pos="0 0 0.01">
      <joint name="pusher_x" type="slide" axis="1 0 0"/>
      <joint name="pusher_y" type="slide" axis="0 1 0"/>
      <geom name="pusher" type="sphere" size="0.01" mass="0.1" rgba="0.2 0.3 0.9 1"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>

  <!-- the only contacts that can occur; pair order is part of the interface (theta rows) -->
  <contact>
    <pair name="bar_floor" geom1="floor" geom2="bar_foot" condim="3"
          friction="1 1 0.005 0.0001 0.0001" solref="0.02 1"/>
    <pair name="stem_floor" geom1="floor" geom2="stem_foot" condim="3"
          friction="1 1 0.005 0.0001 0.0001" solref="0.02 1"/>
    <pair name="bar_pusher" geom1="pusher" geom2="bar" condim="1"
          friction="1 1 0.005 0.0001 0.0001" solref="0.02 1"/>
    <pair name="stem_pusher" geom1="pusher" geom2="stem" condim="1"
          friction="1 1 0.005 0.0001 0.0001" solref="0.02 1"/>
  </contact>

  <actuator>
    <velocity name="vx" joint="pusher_x" kv="10" ctrlrange="-1 1"/>
    <velocity name="vy" joint="pusher_y" kv="10" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
