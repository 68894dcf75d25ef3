<!--
  Push-T (task pusht): the system of the paper's experiments. A spherical pusher pushes a
  small T-shaped block to the origin, yaw 0.

  Units SI. qpos = qvel layout (nq = nv = 5):
    0 block_x    slide  x of the block origin (the stem centre)          [m]
    1 block_y    slide  y of the block origin                            [m]
    2 block_yaw  hinge  yaw about the vertical axis through the origin   [rad], 0 = goal
    3 pusher_x   slide  pusher x                                         [m]
    4 pusher_y   slide  pusher y                                         [m]
  ctrl (nu = 2): commanded pusher velocity (vx, vy) [m/s], velocity actuators
  force = kv (u - v), kv = 0.1, |u| <= 1 m/s.

  The block has no vertical DOF: it rests 0.5 mm into the floor (z = 0.0095, half-height
  0.01). The block, the pusher and the floor collide through the default contype /
  conaffinity, so every contact takes its parameters from its two geoms (friction: the
  larger of the two; solref / solimp: their average, solmix weights 1).
-->
<mujoco model="pusht">
  <compiler angle="radian" autolimits="true"/>

  <!-- timestep is overwritten by the task's make_model(timestep), iterations by its
       solver_iterations option (default 1). MuJoCo's default integrator (Euler) and
       cone (pyramidal). -->
  <option timestep="0.01" solver="Newton" iterations="1" ls_iterations="4"/>

  <default>
    <geom friction="1" solref="0.02 1" solimp="0 0.95 0.005"/>
  </default>

  <visual>
    <quality shadowsize="1024" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.75 0.75 0.75" rgb2="0.65 0.65 0.65" mark="edge" markrgb="0.55 0.55 0.55"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 1.0" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"/>
    <camera name="top" pos="0 0 0.45" xyaxes="1 0 0 0 1 0" fovy="45"/>

    <geom name="floor" type="plane" size="0.3 0.3 0.05" material="grid"/>

    <!-- goal pose (origin, yaw 0): visual only, collides with nothing -->
    <geom name="goal_stem" type="box" size="0.01 0.04 0.0005" pos="0 0 0.0005"
          rgba="0.1 0.7 0.1 0.4" contype="0" conaffinity="0" group="2"/>
    <geom name="goal_bar" type="box" size="0.03 0.01 0.0005" pos="0 0.03 0.0005"
          rgba="0.1 0.7 0.1 0.4" contype="0" conaffinity="0" group="2"/>

    <!-- T block: stem 0.02 x 0.08 at the body origin, bar 0.06 x 0.02 centred at y = 0.03,
         both 0.02 thick; default density 1000 kg/m^3 (mass 0.056 kg). -->
    <body name="block" pos="0 0 0.0095">
      <joint name="block_x" type="slide" axis="1 0 0"/>
      <joint name="block_y" type="slide" axis="0 1 0"/>
      <joint name="block_yaw" type="hinge" axis="0 0 1"/>
      <geom name="stem" type="box" size="0.01 0.04 0.01" rgba="0.85 0.35 0.25 1"/>
      <geom name="bar" type="box" size="0.03 0.01 0.01" pos="0 0.03 0" rgba="0.85 0.35 0.25 1"/>
    </body>

    <!-- pusher: sphere r = 0.01, planar slides only -->
    <body name="pusher" pos="0 0 0.011">
      <joint name="pusher_x" type="slide" axis="1 0 0"/>
      <joint name="pusher_y" type="slide" axis="0 1 0"/>
      <geom name="pusher" type="sphere" size="0.01" rgba="0.2 0.3 0.9 1"/>
    </body>
  </worldbody>

  <actuator>
    <velocity name="vx" joint="pusher_x" kv="0.1" ctrlrange="-1 1"/>
    <velocity name="vy" joint="pusher_y" kv="0.1" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
