<!--
  Universal Robots UR5e, 6 joints: inertial-only model for phrikit.

  Source: MuJoCo Menagerie, google-deepmind/mujoco_menagerie, universal_robots_ur5e/ur5e.xml
  (commit 832d908f4acb54a3ea9d82eebe439c3fa8c3e4b8). Licence of the source: BSD-3-Clause
  (Copyright 2022 DeepMind Technologies Limited; the numbers are Universal Robots').
  Kept from the source: body frames (the base turned half a turn about z), masses, centres of
  mass, inertias, joint axes, ranges (+-2 pi, the elbow +-pi), armature (0.1 kg m^2) of every joint,
  the keyframe "home", and the tool-flange site (the source's "attachment_site", here "flange",
  0.1 m beyond the wrist 3 frame with the flange's z axis pointing out of the tool face).
  Changed: meshes, materials, lights, collision geoms and the position actuators removed; the
  actuators' forcerange (150 N m for the size-3 joints: shoulder pan, shoulder lift, elbow; 28 N m
  for the size-1 wrist joints) kept as the joints' actuatorfrcrange; velocity limits (not in the
  source) from Universal Robots' UR5e technical specifications (e-Series datasheet): 180 deg/s
  on every joint, stored as custom numeric data in rad/s. The source has no joint damping; none added.
-->
<mujoco model="ur5e">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4"/>

  <default>
    <joint axis="0 1 0" range="-6.28319 6.28319" armature="0.1" actuatorfrcrange="-150 150"/>
    <default class="size1">
      <joint actuatorfrcrange="-28 28"/>
    </default>
    <site size="0.01"/>
  </default>

  <custom>
    <numeric name="velocity_limit" data="3.141593 3.141593 3.141593 3.141593 3.141593 3.141593"/>
  </custom>

  <worldbody>
    <body name="base" quat="0 0 0 -1">
      <inertial mass="4.0" pos="0 0 0" diaginertia="0.00443333156 0.00443333156 0.0072"/>
      <body name="shoulder_link" pos="0 0 0.163">
        <inertial mass="3.7" pos="0 0 0" diaginertia="0.0102675 0.0102675 0.00666"/>
        <joint name="shoulder_pan_joint" axis="0 0 1"/>
        <body name="upper_arm_link" pos="0 0.138 0" quat="1 0 1 0">
          <inertial mass="8.393" pos="0 0 0.2125" diaginertia="0.133886 0.133886 0.0151074"/>
          <joint name="shoulder_lift_joint"/>
          <body name="forearm_link" pos="0 -0.131 0.425">
            <inertial mass="2.275" pos="0 0 0.196" diaginertia="0.0311796 0.0311796 0.004095"/>
            <joint name="elbow_joint" range="-3.1415 3.1415"/>
            <body name="wrist_1_link" pos="0 0 0.392" quat="1 0 1 0">
              <inertial mass="1.219" pos="0 0.127 0" diaginertia="0.0025599 0.0025599 0.0021942"/>
              <joint name="wrist_1_joint" class="size1"/>
              <body name="wrist_2_link" pos="0 0.127 0">
                <inertial mass="1.219" pos="0 0 0.1" diaginertia="0.0025599 0.0025599 0.0021942"/>
                <joint name="wrist_2_joint" axis="0 0 1" class="size1"/>
                <body name="wrist_3_link" pos="0 0 0.1">
                  <inertial mass="0.1889" pos="0 0.0771683 0" quat="1 0 0 1"
                      diaginertia="0.000132134 9.90863e-05 9.90863e-05"/>
                  <joint name="wrist_3_joint" class="size1"/>
                  <site name="flange" pos="0 0.1 0" quat="-1 1 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="-1.5708 -1.5708 1.5708 -1.5708 -1.5708 0"/>
  </keyframe>
</mujoco>
