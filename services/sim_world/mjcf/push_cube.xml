<!-- push_cube: push the red cube into the green target square. -->
<mujoco model="push_cube">
  <include file="cell.xml"/>
  <worldbody>
    <site name="target" type="box" pos="0.5 0.15 0.0005" size="0.04 0.04 0.0005" rgba="0.2 0.8 0.3 1"/>
    <body name="cube_a" pos="0.5 0 0.025">
      <freejoint name="cube_a"/>
      <geom type="box" size="0.025 0.025 0.025" mass="0.1" rgba="0.85 0.15 0.15 1" friction="0.8 0.01 0.001"
            condim="4" contype="1" conaffinity="3"/>
    </body>
  </worldbody>
</mujoco>
