<!--
  Franka Research 3 (FR3), 7 joints, Franka Hand as a rigid payload: inertial-only model for phrikit.

  Source: MuJoCo Menagerie, google-deepmind/mujoco_menagerie, franka_fr3/fr3.xml
  (commit 7618485a6b874a1526bf0619f56fd6a45e5efe01; its CHANGELOG, 2025-04-25: armature, damping
  and friction identified in torque control), the hand from franka_emika_panda/hand.xml
  (commit ec982782ddc3b63a41cd9010e406ed272ac49a31) mounted as in franka_emika_panda/panda.xml
  (commit 1b428b08bb26ca6024e7b21e8ff21a59f847eb87). Licence of the sources: Apache-2.0
  (the numbers are Franka Robotics': Menagerie derived the file from franka_description's URDF).
  Kept from the source: body frames, masses, centres of mass, inertias, joint axes, ranges,
  armature (0.195 kg m^2 joints 1-4, 0.074 joints 5-7), damping (0.21 N m s/rad), torque limits
  (87 N m joints 1-4, 12 N m joints 5-7: the joints' actuatorfrcrange); the hand's inertial
  (0.73 kg, the end-effector load Franka's controller reports for the Franka Hand).
  Changed: meshes, materials, actuators (position servos: phrikit's torque replaces them) and the
  finger joints removed; the hand welded to the flange (pos 0 0 0.107, -45 deg about z) with the
  fingers' 2 x 0.015 kg dropped. Kept too: the dry friction (frictionloss 1.137 N m joints 1-4,
  0.763, 0.44, 0.248 N m joints 5-7), which phrikit's plant applies as a regularised Coulomb
  torque (from_mjcf's frictionloss="model"; "ignore" drops it); an end-effector site
  "tcp" added at the Franka Hand's tool centre point, 0.1034 m beyond the flange along the hand's
  z axis (Franka Control Interface documentation, "F_T_EE"); velocity limits (not in the source)
  from Franka's "Limits for Franka Research 3", 2.62 rad/s joints 1-4, 5.26, 4.18, 5.26 rad/s
  joints 5-7, stored as custom numeric data.
  Second source: frankaemika/franka_description, robots/fr3/inertials.yaml (commit
  de0dc86219272db8c0ab6be706940a38ddce73b4). Its masses and centres of mass agree with these to
  the digits given here (relative 2e-6); its rotational inertias are smaller (Frobenius norm of
  the difference 22 % of this file's tensor on link 1, 32-58 % on links 2-6, and link 7's is
  1e-6 kg m^2 against 2.2e-4 here), and those of links 5-7 are nearly singular. Menagerie's README
  says it converted that URDF with MuJoCo's balanceinertia, which does not explain differences on
  links whose tensors are valid, so they come from another version of the URDF's values; this file
  keeps Menagerie's (physically consistent, and the ones its identified damping goes with).
-->
<mujoco model="franka_fr3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4"/>

  <default>
    <joint armature="0.195" damping="0.21" frictionloss="1.137" axis="0 0 1" actuatorfrcrange="-87 87"/>
    <default class="wrist">
      <joint armature="0.074" actuatorfrcrange="-12 12"/>
    </default>
    <site size="0.01"/>
  </default>

  <custom>
    <numeric name="velocity_limit" data="2.62 2.62 2.62 2.62 5.26 4.18 5.26"/>
  </custom>

  <worldbody>
    <body name="fr3_link0">
      <body name="fr3_link1" pos="0 0 0.333">
        <inertial pos="4.128e-07 -0.0181251 -0.0386036" quat="0.998098 -0.0605364 0.00380499 0.0110109"
            mass="2.92747" diaginertia="0.0239286 0.0227246 0.00610634"/>
        <joint name="fr3_joint1" range="-2.7437 2.7437"/>
        <body name="fr3_link2" quat="1 -1 0 0">
          <inertial pos="0.00318289 -0.0743222 0.00881461" quat="0.502599 0.584437 -0.465998 0.434366"
              mass="2.93554" diaginertia="0.0629567 0.0411924 0.0246371"/>
          <joint name="fr3_joint2" range="-1.7837 1.7837"/>
          <body name="fr3_link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial pos="0.0407016 -0.00482006 -0.0289731" quat="0.921025 -0.244161 0.155272 0.260745"
                mass="2.2449" diaginertia="0.0267409 0.0189869 0.0171587"/>
            <joint name="fr3_joint3" range="-2.9007 2.9007"/>
            <body name="fr3_link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial pos="-0.0459101 0.0630493 -0.00851879" quat="0.438018 0.803311 0.00937812 0.403414"
                  mass="2.6156" diaginertia="0.05139 0.0372717 0.0160047"/>
              <joint name="fr3_joint4" range="-3.0421 -0.1518"/>
              <body name="fr3_link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial pos="-0.00160396 0.0292536 -0.0972966" quat="0.919031 0.125604 0.0751531 -0.366003"
                    mass="2.32712" diaginertia="0.0579335 0.0449144 0.0130634"/>
                <joint name="fr3_joint5" class="wrist" frictionloss="0.763" range="-2.8065 2.8065"/>
                <body name="fr3_link6" quat="1 1 0 0">
                  <inertial pos="0.0597131 -0.0410295 -0.0101693" quat="0.621301 0.552665 0.510011 0.220081"
                      mass="1.81704" diaginertia="0.0175039 0.0161123 0.00193529"/>
                  <joint name="fr3_joint6" class="wrist" frictionloss="0.44" range="0.5445 4.5169"/>
                  <body name="fr3_link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial pos="0.00452258 0.00862619 -0.0161633" quat="0.727579 0.0978688 -0.24906 0.63168"
                        mass="0.627143" diaginertia="0.000223836 0.000223642 5.64132e-07"/>
                    <joint name="fr3_joint7" class="wrist" frictionloss="0.248" range="-3.0159 3.0159"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                      <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                      <site name="tcp" pos="0 0 0.1034"/>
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

  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853"/>
  </keyframe>
</mujoco>
