<!--
  The mjcf task's bundled model: a two-link planar arm (links 0.1 m) on a table, torque
  motors at the shoulder and the elbow, a fingertip site and a fixed target site.
  Contact-free (contype = conaffinity = 0): the default of the mjcf task (no model given), a
  one-second smoke test. default.toml holds its cost.
-->
<mujoco model="reach">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0"/>
    <joint damping="0.02" armature="0.001"/>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 1" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="0 0 0.6" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <geom name="table" type="plane" size="0.3 0.3 0.01" rgba="0.8 0.8 0.8 1"/>
    <site name="target" pos="0.12 0.08 0.02" size="0.008" rgba="0.1 0.7 0.1 0.6"/>

    <body name="upper" pos="0 0 0.02">
      <joint name="shoulder" type="hinge" axis="0 0 1"/>
      <geom name="upper" type="capsule" fromto="0 0 0 0.1 0 0" size="0.008" mass="0.05"
            rgba="0.3 0.4 0.9 1"/>
      <body name="lower" pos="0.1 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" range="-2.8 2.8"/>
        <geom name="lower" type="capsule" fromto="0 0 0 0.1 0 0" size="0.007" mass="0.04"
              rgba="0.9 0.4 0.3 1"/>
        <site name="fingertip" pos="0.1 0 0" size="0.006"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="shoulder" joint="shoulder" gear="1" ctrlrange="-0.1 0.1"/>
    <motor name="elbow" joint="elbow" gear="1" ctrlrange="-0.1 0.1"/>
  </actuator>
</mujoco>
