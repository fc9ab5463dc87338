<!-- Franka Panda with the Franka Hand, modelled for Patch Policy's simulated
     cell from Franka's published modified-DH table (the one
     services/franka_bridge/src/kinematics.cpp uses): body i sits at
     (a_{i-1}, -d_i sin(alpha_{i-1}), d_i cos(alpha_{i-1})) in body i-1,
     rotated by alpha_{i-1} about x, and turns about its own z axis.
     Joint ranges, velocity and torque limits: Franka's datasheet.
     Masses and centres of mass: the identified values of Gaz et al.,
     "Dynamic Identification of the Franka Emika Panda Robot" (RA-L 2019);
     inertia tensors: solid capsules of the link's size with that mass
     (an approximation, documented in docs/SIMULATION.md). armature: the
     reflected rotor inertia (gear ratio ~100), which also keeps the 1 kHz
     joint impedance loop well inside the integrator's stability region.
     Collision geometry: capsules and boxes (contype 2: the arm touches the
     table and objects, never itself). -->
<mujoco model="panda">
  <default>
    <default class="panda">
      <joint armature="0.1" damping="0.2" frictionloss="0.0" limited="true"/>
      <geom type="capsule" contype="2" conaffinity="0" group="0" rgba="0.93 0.93 0.93 1" density="0"/>
      <default class="finger">
        <geom type="box" friction="1.5 0.02 0.002" condim="4" solref="0.004 1" solimp="0.95 0.99 0.001"
              rgba="0.25 0.25 0.25 1" contype="2" conaffinity="1"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="link0" childclass="panda">
      <geom fromto="-0.04 0 0.02 0 0 0.20" size="0.075" rgba="0.85 0.85 0.85 1"/>
      <body name="link1" pos="0 0 0.333">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684" diaginertia="0.032 0.032 0.011"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <geom fromto="0 0 -0.14 0 0 -0.03" size="0.06"/>
        <body name="link2" quat="0.70710678 -0.70710678 0 0">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926" diaginertia="0.0035 0.0011 0.0035"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628"/>
          <geom fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
          <geom fromto="0 0 0 0 -0.20 0" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604" diaginertia="0.026 0.026 0.007"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <geom fromto="0 0 -0.10 0 0 -0.03" size="0.06"/>
            <geom fromto="0.0825 0 -0.06 0.0825 0 0.06" size="0.055"/>
            <body name="link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895" diaginertia="0.028 0.009 0.028"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
              <geom fromto="-0.0825 0.08 0 -0.0825 0.20 0" size="0.055"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946" diaginertia="0.012 0.011 0.002"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973"/>
                <geom fromto="0 0 -0.26 0 0 -0.08" size="0.05"/>
                <geom fromto="0 0.08 -0.08 0 0.08 0" size="0.035"/>
                <body name="link6" quat="0.70710678 0.70710678 0 0">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555" diaginertia="0.002 0.004 0.004"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525"/>
                  <geom fromto="0 0 -0.04 0 0 0.02" size="0.05"/>
                  <geom fromto="0 0 0 0.088 0 0" size="0.045"/>
                  <body name="link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522" diaginertia="0.001 0.001 0.0007"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973"/>
                    <geom fromto="0 0 -0.02 0 0 0.08" size="0.045"/>
                    <!-- flange (d = 0.107), then the hand turned -45 deg about z -->
                    <body name="hand" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343">
                      <inertial pos="-0.01 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                      <geom type="box" pos="0 0 0.03" size="0.025 0.095 0.028" rgba="0.9 0.9 0.9 1"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.004" rgba="1 0 0 0.6" group="3"/>
                      <camera name="wrist" pos="0.065 0 0.03" xyaxes="0 -1 0 -1 0 0" fovy="75"/>
                      <body name="finger_left" pos="0 0 0.0584">
                        <inertial pos="0 0.01 0.03" mass="0.015" diaginertia="2.4e-6 2.4e-6 1.0e-6"/>
                        <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.04" damping="5" armature="0.05"/>
                        <geom class="finger" pos="0 0.008 0.045" size="0.011 0.008 0.022"/>
                      </body>
                      <body name="finger_right" pos="0 0 0.0584">
                        <inertial pos="0 -0.01 0.03" mass="0.015" diaginertia="2.4e-6 2.4e-6 1.0e-6"/>
                        <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.04" damping="5" armature="0.05"/>
                        <geom class="finger" pos="0 -0.008 0.045" size="0.011 0.008 0.022"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- Franka Hand: each finger a position servo on half the commanded
         width, force limited to the hand's 70 N continuous force; the
         commanded width moves at the rated 0.1 m/s (rate-limited in the world). -->
    <position name="finger_left" joint="finger_left" kp="2000" forcerange="-70 70" ctrlrange="0 0.04" forcelimited="true" ctrllimited="true"/>
    <position name="finger_right" joint="finger_right" kp="2000" forcerange="-70 70" ctrlrange="0 0.04" forcelimited="true" ctrllimited="true"/>
  </actuator>
</mujoco>
