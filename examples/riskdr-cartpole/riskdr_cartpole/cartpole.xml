<mujoco model="cartpole">
  <!-- A cart on a frictionless rail, a pole on a hinge, a force on the cart.
       No contacts at all (contype = conaffinity = 0): the physics is cheap to compile. -->
  <compiler angle="radian"/>
  <option timestep="0.01" integrator="implicitfast"/>
  <visual>
    <global offwidth="320" offheight="240"/>
  </visual>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1"/>
    <camera name="side" pos="0 -3 1.2" xyaxes="1 0 0 0 0.2 1"/>
    <geom name="floor" type="plane" size="3 1 0.1" rgba="0.8 0.85 0.9 1"/>
    <geom name="rail" type="capsule" fromto="-2 0 1 2 0 1" size="0.01" rgba="0.4 0.4 0.4 1"/>
    <body name="cart" pos="0 0 1">
      <joint name="slider" type="slide" axis="1 0 0" damping="0.1"/>
      <geom name="cart" type="box" size="0.1 0.06 0.04" mass="1" rgba="0.2 0.4 0.8 1"/>
      <body name="pole">
        <!-- hinge angle 0 = upright -->
        <joint name="hinge" type="hinge" axis="0 1 0" damping="0.01"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 0.6" size="0.02" mass="0.1"
              rgba="0.9 0.5 0.1 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="slider" gear="10" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
