<!--
  Pivot (tasks/riskdr_pivot/pivot.xml) for the mjcf task: the same model (the cost names
  its bodies box and pusher, whose frame origins are the box's centre and the pusher's).
  A spherical pusher tips a box over the edge of a step by +90 degrees, in the x-z plane.

  Units SI. qpos = qvel layout (nq = nv = 5):
    0 box_x      slide  x of the box centre                                  [m]
    1 box_z      slide  height of the box centre above resting on the floor [m]
    2 box_pitch  hinge  rotation about +y (positive tips the top towards +x) [rad]
    3 pusher_x   slide  pusher x                                             [m]
    4 pusher_z   slide  pusher height                                        [m]
  ctrl (nu = 2): commanded pusher velocity (vx, vz) [m/s], velocity servos kv = 10,
  |u| <= 0.5 m/s. The pusher is gravity-compensated.

  The box (0.08 x 0.06 deep x 0.06 high) starts on the floor left of a 1.5 cm step whose
  top-left edge is the line x = 0, z = 0.015. Tipped by +90 degrees about that edge it comes
  to rest standing on the step, its centre at (0.015, 0.055). Collision is through the
  declared <pair>s only (see tasks/riskdr_pivot/pivot.xml).
-->
<mujoco model="pivot">
  <compiler angle="radian" autolimits="true"/>

  <!-- timestep is overwritten by the planner (planner.dt) and the true model (episode.exec_dt) -->
  <option timestep="0.01" integrator="implicitfast" solver="Newton" cone="pyramidal"
          iterations="6" ls_iterations="8" tolerance="1e-6" gravity="0 0 -9.81"/>

  <visual>
    <quality shadowsize="1024" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.75 0.75 0.75" rgb2="0.65 0.65 0.65" mark="edge" markrgb="0.55 0.55 0.55"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 -0.6 0.8" dir="0 0.6 -0.8" directional="true"
           diffuse="0.5 0.5 0.5"/>
    <camera name="side" pos="-0.03 -0.42 0.06" xyaxes="1 0 0 0 0 1" fovy="45"/>

    <geom name="floor" type="plane" size="0.5 0.5 0.05" material="grid"
          contype="0" conaffinity="0"/>
    <!-- the step: x in [0, 0.2], z in [0, 0.015]; its top-left edge rounded by a capsule
         (radius 3 mm, along y) that lies inside the box and touches its two faces -->
    <geom name="step" type="box" size="0.1 0.06 0.0075" pos="0.1 0 0.0075"
          rgba="0.45 0.45 0.5 1" contype="0" conaffinity="0"/>
    <geom name="step_edge" type="capsule" size="0.003 0.06" pos="0.003 0 0.012"
          quat="0.70710678 0.70710678 0 0" rgba="0.45 0.45 0.5 1" contype="0"
          conaffinity="0" group="3"/>

    <!-- goal pose (standing on the step after a +90 degree pivot): visual only -->
    <geom name="goal" type="box" size="0.03 0.0305 0.04" pos="0.015 0 0.055"
          rgba="0.1 0.7 0.1 0.25" contype="0" conaffinity="0" group="2"/>

    <!-- the box: density 500 kg/m^3 (0.144 kg); resting on the floor at box_z = 0 -->
    <body name="box" pos="0 0 0.03">
      <joint name="box_x" type="slide" axis="1 0 0"/>
      <joint name="box_z" type="slide" axis="0 0 1"/>
      <joint name="box_pitch" type="hinge" axis="0 1 0"/>
      <geom name="box" type="box" size="0.04 0.03 0.03" density="500"
            rgba="0.85 0.35 0.25 1" contype="0" conaffinity="0"/>
      <!-- corner spheres: centres inset by their radius, so their surfaces are flush -->
      <geom name="corner_bl" type="sphere" size="0.004" pos="-0.036 0 -0.026" mass="0"
            contype="0" conaffinity="0" group="3"/>
      <geom name="corner_br" type="sphere" size="0.004" pos="0.036 0 -0.026" mass="0"
            contype="0" conaffinity="0" group="3"/>
      <geom name="corner_tr" type="sphere" size="0.004" pos="0.036 0 0.026" mass="0"
            contype="0" conaffinity="0" group="3"/>
      <geom name="corner_tl" type="sphere" size="0.004" pos="-0.036 0 0.026" mass="0"
            contype="0" conaffinity="0" group="3"/>
      <!-- a stripe on the front face shows the rotation -->
      <geom name="stripe" type="box" size="0.036 0.0005 0.004" pos="0 -0.0305 0.02"
            rgba="0.95 0.9 0.3 1" contype="0" conaffinity="0" mass="0"/>
    </body>

    <!-- the pusher: planar slides in x and z, gravity-compensated -->
    <body name="pusher" pos="0 0 0" gravcomp="1">
      <joint name="pusher_x" type="slide" axis="1 0 0"/>
      <joint name="pusher_z" type="slide" axis="0 0 1"/>
      <geom name="pusher" type="sphere" size="0.01" mass="0.05" rgba="0.2 0.3 0.9 1"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>

  <!-- the only contacts that can occur; pair order is part of the interface (theta rows) -->
  <contact>
    <pair name="corner_bl_floor" geom1="floor" geom2="corner_bl" condim="3" friction="1 1"/>
    <pair name="corner_br_floor" geom1="floor" geom2="corner_br" condim="3" friction="1 1"/>
    <pair name="corner_tr_floor" geom1="floor" geom2="corner_tr" condim="3" friction="1 1"/>
    <pair name="corner_tl_floor" geom1="floor" geom2="corner_tl" condim="3" friction="1 1"/>
    <pair name="corner_bl_step" geom1="step" geom2="corner_bl" condim="3" friction="1 1"/>
    <pair name="corner_br_step" geom1="step" geom2="corner_br" condim="3" friction="1 1"/>
    <pair name="corner_tr_step" geom1="step" geom2="corner_tr" condim="3" friction="1 1"/>
    <pair name="corner_tl_step" geom1="step" geom2="corner_tl" condim="3" friction="1 1"/>
    <pair name="edge_box" geom1="step_edge" geom2="box" condim="3" friction="1 1"/>
    <pair name="pusher_box" geom1="pusher" geom2="box" condim="3" friction="0.5 0.5"/>
    <pair name="pusher_floor" geom1="floor" geom2="pusher" condim="1"/>
    <pair name="pusher_step" geom1="step" geom2="pusher" condim="1"/>
  </contact>

  <actuator>
    <velocity name="vx" joint="pusher_x" kv="10" ctrlrange="-0.5 0.5"/>
    <velocity name="vz" joint="pusher_z" kv="10" ctrlrange="-0.5 0.5"/>
  </actuator>
</mujoco>
