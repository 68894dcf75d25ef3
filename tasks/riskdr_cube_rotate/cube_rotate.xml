<!--
  Cube rotation for riskdr: three planar two-link fingers turn a free cube on a palm.

  Units SI. qpos layout (nq = 17), qvel layout (nv = 15):
    qpos 0-2   cube position (x, y, z) [m] (free joint)    qvel 0-2   cube linear velocity
    qpos 3-6   cube quaternion (w, x, y, z)                qvel 3-5   cube angular velocity
    qpos 7-12  finger joints f0_a f0_b f1_a f1_b f2_a f2_b  qvel 6-11  [rad], [rad/s]
    qpos 13-16 target quaternion (ball joint)               qvel 12-14 (always zero)
  ctrl (nu = 6): position-servo targets of the six finger joints [rad] (kp = 1 N m/rad).

  The palm is the plane z = 0 around the origin; the 5 cm cube rests on it. Each finger's
  base sits 0.12 m from the palm centre at cube mid-height; its two hinges have vertical
  axes, so its fingertip (a sphere) moves in the horizontal plane and can push the cube's
  faces. The fingers cannot lift the cube: the task is reorientation about the vertical axis
  (the rotation group that a face-down cube on a palm can reach).

  The target orientation is the quaternion of a ball joint on a non-colliding "ghost" cube,
  so costs that see only (qpos, qvel, ctrl, params) see the target; nothing acts on that
  joint (its centre of mass is on the joint axis, no damping, no contacts), so its velocity
  stays zero and its quaternion constant.

  Collision is through the declared <pair>s only (every geom has contype = conaffinity = 0):
  cube-palm and each fingertip-cube.
-->
<mujoco model="cube_rotate">
  <compiler angle="radian" autolimits="true"/>

  <!-- timestep is overwritten by riskdr_cube_rotate.task.make_model(timestep) -->
  <option timestep="0.01" integrator="implicitfast" solver="Newton" cone="pyramidal"
          iterations="6" ls_iterations="8" tolerance="1e-6" gravity="0 0 -9.81"/>

  <visual>
    <quality shadowsize="1024" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>

  <default>
    <default class="finger">
      <joint type="hinge" axis="0 0 1" damping="0.05" armature="0.005"/>
    </default>
    <default class="link">
      <geom type="capsule" size="0.006" density="1000" rgba="0.55 0.55 0.6 1"
            contype="0" conaffinity="0"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.75 0.75 0.75" rgb2="0.65 0.65 0.65" mark="edge" markrgb="0.55 0.55 0.55"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 1" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"/>
    <camera name="view" pos="0 -0.32 0.34" xyaxes="1 0 0 0 0.73 0.68" fovy="45"/>

    <geom name="palm" type="plane" size="0.3 0.3 0.05" material="grid"
          contype="0" conaffinity="0"/>
    <!-- the hand region: the cube counts as dropped beyond 5 cm from the centre (visual) -->
    <geom name="region" type="cylinder" size="0.05 0.0005" pos="0 0 0.0005"
          rgba="0.2 0.6 0.2 0.25" contype="0" conaffinity="0" group="2"/>

    <!-- the cube: 5 cm, 0.05 kg; coloured marks on its +x, +y, +z faces -->
    <body name="cube" pos="0 0 0.025">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="0.025 0.025 0.025" mass="0.05"
            rgba="0.85 0.8 0.7 1" contype="0" conaffinity="0"/>
      <geom type="box" size="0.0005 0.012 0.012" pos="0.025 0 0" rgba="0.9 0.2 0.2 1" contype="0" conaffinity="0" mass="0"/>
      <geom type="box" size="0.012 0.0005 0.012" pos="0 0.025 0" rgba="0.2 0.8 0.2 1" contype="0" conaffinity="0" mass="0"/>
      <geom type="box" size="0.012 0.012 0.0005" pos="0 0 0.025" rgba="0.2 0.3 0.9 1" contype="0" conaffinity="0" mass="0"/>
    </body>

    <!-- finger 0: base at 90 degrees, pointing at the palm centre -->
    <body name="f0_base" pos="0.000000 0.120000 0.025" quat="-0.70710678 0 0 0.70710678">
      <geom name="f0_mount" type="cylinder" size="0.012 0.02" pos="0 0 0" rgba="0.3 0.3 0.35 1"
            contype="0" conaffinity="0" mass="0"/>
      <body name="f0_proximal">
        <joint name="f0_a" class="finger" range="-1.2 1.2"/>
        <geom name="f0_link1" class="link" fromto="0 0 0 0.05 0 0"/>
        <body name="f0_distal" pos="0.05 0 0">
          <joint name="f0_b" class="finger" range="-0.3 2.2"/>
          <geom name="f0_link2" class="link" fromto="0 0 0 0.05 0 0"/>
          <geom name="f0_tip" type="sphere" size="0.008" pos="0.05 0 0" mass="0.005"
                rgba="0.2 0.3 0.9 1" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>
    <!-- finger 1: base at 210 degrees, pointing at the palm centre -->
    <body name="f1_base" pos="-0.103923 -0.060000 0.025" quat="-0.96592583 0 0 -0.25881905">
      <geom name="f1_mount" type="cylinder" size="0.012 0.02" pos="0 0 0" rgba="0.3 0.3 0.35 1"
            contype="0" conaffinity="0" mass="0"/>
      <body name="f1_proximal">
        <joint name="f1_a" class="finger" range="-1.2 1.2"/>
        <geom name="f1_link1" class="link" fromto="0 0 0 0.05 0 0"/>
        <body name="f1_distal" pos="0.05 0 0">
          <joint name="f1_b" class="finger" range="-0.3 2.2"/>
          <geom name="f1_link2" class="link" fromto="0 0 0 0.05 0 0"/>
          <geom name="f1_tip" type="sphere" size="0.008" pos="0.05 0 0" mass="0.005"
                rgba="0.2 0.3 0.9 1" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>
    <!-- finger 2: base at 330 degrees, pointing at the palm centre -->
    <body name="f2_base" pos="0.103923 -0.060000 0.025" quat="-0.25881905 0 0 -0.96592583">
      <geom name="f2_mount" type="cylinder" size="0.012 0.02" pos="0 0 0" rgba="0.3 0.3 0.35 1"
            contype="0" conaffinity="0" mass="0"/>
      <body name="f2_proximal">
        <joint name="f2_a" class="finger" range="-1.2 1.2"/>
        <geom name="f2_link1" class="link" fromto="0 0 0 0.05 0 0"/>
        <body name="f2_distal" pos="0.05 0 0">
          <joint name="f2_b" class="finger" range="-0.3 2.2"/>
          <geom name="f2_link2" class="link" fromto="0 0 0 0.05 0 0"/>
          <geom name="f2_tip" type="sphere" size="0.008" pos="0.05 0 0" mass="0.005"
                rgba="0.2 0.3 0.9 1" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>

    <!-- the target orientation: a ghost cube on a ball joint, beside the hand -->
    <body name="target" pos="-0.12 0.12 0.06">
      <joint name="target" type="ball"/>
      <geom name="target" type="box" size="0.025 0.025 0.025" mass="0.05"
            rgba="0.85 0.8 0.7 0.3" contype="0" conaffinity="0"/>
      <geom type="box" size="0.0005 0.012 0.012" pos="0.025 0 0" rgba="0.9 0.2 0.2 0.4" contype="0" conaffinity="0" mass="0"/>
      <geom type="box" size="0.012 0.0005 0.012" pos="0 0.025 0" rgba="0.2 0.8 0.2 0.4" contype="0" conaffinity="0" mass="0"/>
      <geom type="box" size="0.012 0.012 0.0005" pos="0 0 0.025" rgba="0.2 0.3 0.9 0.4" contype="0" conaffinity="0" mass="0"/>
    </body>
  </worldbody>

  <!-- the only contacts that can occur; pair order is part of the interface (theta rows) -->
  <contact>
    <pair name="cube_palm" geom1="palm" geom2="cube" condim="3" friction="0.5 0.5"/>
    <pair name="f0_tip_cube" geom1="f0_tip" geom2="cube" condim="3" friction="1 1"/>
    <pair name="f1_tip_cube" geom1="f1_tip" geom2="cube" condim="3" friction="1 1"/>
    <pair name="f2_tip_cube" geom1="f2_tip" geom2="cube" condim="3" friction="1 1"/>
  </contact>

  <actuator>
    <position name="f0_a" joint="f0_a" kp="1" ctrlrange="-1.2 1.2"/>
    <position name="f0_b" joint="f0_b" kp="1" ctrlrange="-0.3 2.2"/>
    <position name="f1_a" joint="f1_a" kp="1" ctrlrange="-1.2 1.2"/>
    <position name="f1_b" joint="f1_b" kp="1" ctrlrange="-0.3 2.2"/>
    <position name="f2_a" joint="f2_a" kp="1" ctrlrange="-1.2 1.2"/>
    <position name="f2_b" joint="f2_b" kp="1" ctrlrange="-0.3 2.2"/>
  </actuator>
</mujoco>
