<!-- The robot cell shared by every task: the Panda on a table (table top
     at z = 0, the robot base frame is the world frame), lights, and the
     fixed third-person camera. Tasks include it and add their objects. -->
<mujoco model="cell">
  <compiler angle="radian"/>
  <!-- 1 kHz control; the world integrates two 0.5 ms steps per cycle -->
  <option timestep="0.0005" integrator="Euler" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="1024" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.26 0.28 0.30" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
    <material name="table" rgba="0.62 0.52 0.40 1"/>
  </asset>
  <include file="panda.xml"/>
  <worldbody>
    <light pos="0.6 -0.6 1.6" dir="-0.2 0.4 -1" diffuse="0.6 0.6 0.6" castshadow="true"/>
    <light pos="0.6 0.8 1.4" dir="0 -0.5 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor" contype="1" conaffinity="3"/>
    <!-- The table: a box to look at; its top collides as a plane (MuJoCo
         2.2's box-box collider launches cubes resting on a large box at some
         yaws; plane-box contacts are robust). Objects never leave the top. -->
    <geom name="table" type="box" pos="0.45 0 -0.02" size="0.65 0.6 0.02" material="table" contype="0" conaffinity="0"/>
    <geom name="table_top" type="plane" pos="0.45 0 0" size="0.65 0.6 0.01" rgba="0 0 0 0" contype="1" conaffinity="3"
          friction="0.8 0.01 0.001"/>
    <!-- The front camera frames the workspace (objects are placed in x 0.38-0.62,
         y -0.18-0.18): 0.83 m from (0.48, 0, 0.02), 55 degrees down, fovy 45, so
         at 112 x 112 a 5 cm cube spans about 8 pixels. (Until 2026-12-22 it stood at
         (1.30, 0, 0.75), 28 degrees down with fovy 55: the table filled the lower
         third of the image and a cube spanned about 5 pixels at 112.) -->
    <camera name="front" pos="0.95 0 0.70" xyaxes="0 1 0 -0.822 0 0.568" fovy="45"/>
  </worldbody>
</mujoco>
