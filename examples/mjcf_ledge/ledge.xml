<!--
  Ledge: slide a flat book along a table until it overhangs the table's edge by 3 cm, without
  tipping it over the edge (a pre-grasp: the overhanging end can be grasped). A spherical
  pusher moves in the vertical x-z plane; the book's centre of mass must stay on the table.

  Units SI. qpos = qvel layout (nq = nv = 5):
    0 book_x     slide  x of the book's centre (0 = over the table's edge)    [m]
    1 book_z     slide  height of the book's centre above resting on the table [m]
    2 book_pitch hinge  rotation about +y                                     [rad]
    3 pusher_x   slide  pusher x                                              [m]
    4 pusher_z   slide  pusher height                                         [m]
  ctrl (nu = 2): commanded pusher velocity (vx, vz) [m/s], velocity servos kv = 10,
  |u| <= 0.5 m/s. The pusher is gravity-compensated.

  The table's top is z = 0 for x in [-0.4, 0]; its edge is a thin capsule (radius 3 mm) on
  which an overhanging book pivots. The book (0.12 x 0.08 x 0.02 m, 96 g) rests on it when
  book_z = 0. A book pushed past x = 0 tips over the edge and falls to the floor 0.3 m
  below.

  Collision is through the declared <pair>s only (every geom has contype = conaffinity = 0),
  as in tasks/riskdr_pivot: small spheres at the book's corners (flush with its faces) touch
  the table and the floor; the table's edge touches the book's faces; the pusher touches the
  book (with friction) and, frictionless, the table and the floor. Book-table friction is the
  four corner_*_table pairs and edge_book.
-->
<mujoco model="ledge">
  <compiler angle="radian" autolimits="true"/>

  <!-- timestep is overwritten by the planner (planner.dt) and the true model (episode.exec_dt) -->
  <option timestep="0.01" integrator="implicitfast" solver="Newton" cone="pyramidal"
          iterations="6" ls_iterations="8" tolerance="1e-6" gravity="0 0 -9.81"/>

  <visual>
    <quality shadowsize="1024" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0"/>
    <pair condim="3"/>
  </default>

  <worldbody>
    <light name="sun" pos="0 -0.6 0.8" dir="0 0.6 -0.8" directional="true"
           diffuse="0.5 0.5 0.5"/>
    <camera name="side" pos="-0.12 -0.5 0.02" xyaxes="1 0 0 0 0 1" fovy="40"/>

    <geom name="floor" type="plane" pos="0 0 -0.3" size="0.6 0.3 0.05" rgba="0.7 0.7 0.7 1"/>
    <geom name="table" type="box" size="0.2 0.06 0.01" pos="-0.2 0 -0.01"
          rgba="0.55 0.4 0.3 1"/>
    <geom name="table_edge" type="capsule" size="0.003 0.06" pos="-0.003 0 -0.003"
          quat="0.70710678 0.70710678 0 0" rgba="0.55 0.4 0.3 1" group="3"/>

    <!-- the goal: the book's centre 3 cm short of the edge (visual only) -->
    <site name="goal" pos="-0.03 0 0.01" size="0.06 0.041 0.0105" type="box"
          rgba="0.1 0.7 0.1 0.25"/>

    <body name="book" pos="0 0 0.01">
      <joint name="book_x" type="slide" axis="1 0 0"/>
      <joint name="book_z" type="slide" axis="0 0 1"/>
      <joint name="book_pitch" type="hinge" axis="0 1 0"/>
      <geom name="book" type="box" size="0.06 0.04 0.01" density="500"
            rgba="0.2 0.35 0.75 1"/>
      <geom name="corner_bl" type="sphere" size="0.003" pos="-0.057 0 -0.007" mass="0"
            group="3"/>
      <geom name="corner_br" type="sphere" size="0.003" pos="0.057 0 -0.007" mass="0"
            group="3"/>
      <geom name="corner_tr" type="sphere" size="0.003" pos="0.057 0 0.007" mass="0"
            group="3"/>
      <geom name="corner_tl" type="sphere" size="0.003" pos="-0.057 0 0.007" mass="0"
            group="3"/>
      <site name="book_center" pos="0 0 0" size="0.004"/>
      <!-- where the pusher's centre touches the book's left face at mid-height -->
      <site name="book_left" pos="-0.07 0 0" size="0.003" rgba="1 1 0 0.5"/>
    </body>

    <body name="pusher" pos="0 0 0" gravcomp="1">
      <joint name="pusher_x" type="slide" axis="1 0 0"/>
      <joint name="pusher_z" type="slide" axis="0 0 1"/>
      <geom name="pusher" type="sphere" size="0.01" mass="0.05" rgba="0.9 0.3 0.2 1"/>
      <site name="pusher" pos="0 0 0" size="0.004"/>
    </body>
  </worldbody>

  <contact>
    <pair name="corner_bl_table" geom1="table" geom2="corner_bl" friction="0.4 0.4"/>
    <pair name="corner_br_table" geom1="table" geom2="corner_br" friction="0.4 0.4"/>
    <pair name="corner_tr_table" geom1="table" geom2="corner_tr" friction="0.4 0.4"/>
    <pair name="corner_tl_table" geom1="table" geom2="corner_tl" friction="0.4 0.4"/>
    <pair name="edge_book" geom1="table_edge" geom2="book" friction="0.4 0.4"/>
    <pair name="corner_bl_floor" geom1="floor" geom2="corner_bl" friction="0.8 0.8"/>
    <pair name="corner_br_floor" geom1="floor" geom2="corner_br" friction="0.8 0.8"/>
    <pair name="corner_tr_floor" geom1="floor" geom2="corner_tr" friction="0.8 0.8"/>
    <pair name="corner_tl_floor" geom1="floor" geom2="corner_tl" friction="0.8 0.8"/>
    <pair name="pusher_book" geom1="pusher" geom2="book" friction="0.5 0.5"/>
    <pair name="pusher_table" geom1="table" geom2="pusher" condim="1"/>
    <pair name="pusher_floor" geom1="floor" geom2="pusher" condim="1"/>
  </contact>

  <actuator>
    <velocity name="vx" joint="pusher_x" kv="10" ctrlrange="-0.5 0.5"/>
    <velocity name="vz" joint="pusher_z" kv="10" ctrlrange="-0.5 0.5"/>
  </actuator>
</mujoco>
