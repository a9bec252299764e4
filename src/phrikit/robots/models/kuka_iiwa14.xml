<!--
  KUKA LBR iiwa 14 R820, 7 joints: inertial-only model for phrikit.

  Source: MuJoCo Menagerie, google-deepmind/mujoco_menagerie, kuka_iiwa_14/iiwa14.xml
  (commit c71a0fa7ee4ebd1c7bc957418eb0f82c7bc1e035). Licence of the source: BSD-3-Clause
  (Copyright 2023 DeepMind Technologies Limited; the numbers are KUKA's).
  Kept from the source: body frames, masses, centres of mass, inertias with their principal-axis
  orientations, joint axes, ranges (+-170 deg joints 1, 3, 5; +-120 deg joints 2, 4, 6; +-175 deg
  joint 7), the keyframe "home", and the media-flange site (the source's "attachment_site", here
  "flange", 0.045 m along link 7's z axis).
  Changed: meshes, materials, lights, collision geoms, contact exclusions and the position
  actuators removed; torque and velocity limits (not in the source) from KUKA's LBR iiwa 14 R820
  specification (max. torque 320, 320, 176, 176, 110, 40, 40 N m; max. speed 85, 85, 100, 75,
  130, 135, 135 deg/s), the torques as actuatorfrcrange, the speeds as custom numeric data in
  rad/s. The source has no armature and no joint damping; none added (M is the links' alone).
-->
<mujoco model="kuka_iiwa14">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4"/>

  <default>
    <joint axis="0 0 1"/>
    <default class="joint1">
      <joint range="-2.96706 2.96706"/>
    </default>
    <default class="joint2">
      <joint range="-2.0944 2.0944"/>
    </default>
    <default class="joint3">
      <joint range="-3.05433 3.05433"/>
    </default>
    <site size="0.01"/>
  </default>

  <custom>
    <numeric name="velocity_limit" data="1.48353 1.48353 1.74533 1.30900 2.26893 2.35619 2.35619"/>
  </custom>

  <worldbody>
    <body name="base">
      <inertial mass="5" pos="-0.1 0 0.07" diaginertia="0.05 0.06 0.03"/>
      <body name="link1" pos="0 0 0.1575">
        <inertial mass="5.76" pos="0 -0.03 0.12" diaginertia="0.0333 0.033 0.0123"/>
        <joint name="joint1" class="joint1" actuatorfrcrange="-320 320"/>
        <body name="link2" pos="0 0 0.2025" quat="0 0 1 1">
          <inertial mass="6.35" pos="0.0003 0.059 0.042" diaginertia="0.0305 0.0304 0.011" quat="0 0 1 1"/>
          <joint name="joint2" class="joint2" actuatorfrcrange="-320 320"/>
          <body name="link3" pos="0 0.2045 0" quat="0 0 1 1">
            <inertial mass="3.5" pos="0 0.03 0.13" diaginertia="0.025 0.0238 0.0076"/>
            <joint name="joint3" class="joint1" actuatorfrcrange="-176 176"/>
            <body name="link4" pos="0 0 0.2155" quat="1 1 0 0">
              <inertial mass="3.5" pos="0 0.067 0.034" diaginertia="0.017 0.0164 0.006" quat="1 1 0 0"/>
              <joint name="joint4" class="joint2" actuatorfrcrange="-176 176"/>
              <body name="link5" pos="0 0.1845 0" quat="0 0 1 1">
                <inertial mass="3.5" pos="0.0001 0.021 0.076" diaginertia="0.01 0.0087 0.00449"/>
                <joint name="joint5" class="joint1" actuatorfrcrange="-110 110"/>
                <body name="link6" pos="0 0 0.2155" quat="1 1 0 0">
                  <inertial mass="1.8" pos="0 0.0006 0.0004" diaginertia="0.0049 0.0047 0.0036" quat="1 1 0 0"/>
                  <joint name="joint6" class="joint2" actuatorfrcrange="-40 40"/>
                  <body name="link7" pos="0 0.081 0" quat="0 0 1 1">
                    <inertial mass="1.2" pos="0 0 0.02" diaginertia="0.001 0.001 0.001"/>
                    <joint name="joint7" class="joint3" actuatorfrcrange="-40 40"/>
                    <site name="flange" pos="0 0 0.045"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0.785398 0 -1.5708 0 0 0"/>
  </keyframe>
</mujoco>
