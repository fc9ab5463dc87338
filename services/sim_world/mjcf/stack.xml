<!-- stack: put the red cube on top of the blue cube. -->
<mujoco model="stack">
  <include file="cell.xml"/>
  <worldbody>
    <body name="cube_a" pos="0.5 0 0.025">
      <freejoint name="cube_a"/>
      <geom type="box" size="0.025 0.025 0.025" mass="0.1" rgba="0.85 0.15 0.15 1" friction="1 0.01 0.001"
            condim="4" contype="1" conaffinity="3"/>
    </body>
    <body name="cube_b" pos="0.5 0.15 0.025">
      <freejoint name="cube_b"/>
      <geom type="box" size="0.025 0.025 0.025" mass="0.1" rgba="0.15 0.3 0.85 1" friction="1 0.01 0.001"
            condim="4" contype="1" conaffinity="3"/>
    </body>
  </worldbody>
</mujoco>
