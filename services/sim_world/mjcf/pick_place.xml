<!-- pick_place: pick the red cube up and place it on the green platform. -->
<mujoco model="pick_place">
  <include file="cell.xml"/>
  <worldbody>
    <body name="platform" pos="0.5 0.15 0.02">
      <geom name="platform" type="box" size="0.05 0.05 0.02" rgba="0.2 0.7 0.3 1" contype="1" conaffinity="3"
            friction="0.8 0.01 0.001"/>
      <site name="target" type="box" pos="0 0 0.0205" size="0.03 0.03 0.0005" rgba="0.6 0.95 0.6 1"/>
    </body>
    <body name="cube_a" pos="0.5 0 0.025">
      <freejoint name="cube_a"/>
      <geom type="box" size="0.025 0.025 0.025" mass="0.1" rgba="0.85 0.15 0.15 1" friction="1 0.01 0.001"
            condim="4" contype="1" conaffinity="3"/>
    </body>
  </worldbody>
</mujoco>
