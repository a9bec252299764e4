# Section 4.2 of Chen et al. (Electronics 2025, 14(24), 4862) transplanted to a Franka Emika Panda:
# Cartesian admittance outer loop with differential inverse kinematics, a minimum-jerk reach in
# front of the robot, a 3-D human push from 10 s to 15 s, a joint disturbance scaled to the
# Panda's torque limits; ARINNSE, RISE and PD + gravity compared.
# The arm is phrikit's inertial-only Panda (src/phrikit/robots/models/franka_panda.xml, from
# MuJoCo Menagerie; torque limits 87/87/87/87/12/12/12 N m). "paper" marks a value taken from the
# paper's Section 4.2; every other value is phrikit's choice for the Panda, with its reason.
# Units: SI throughout (rad, m, N, N m, kg, s).

name: panda_hri
title: "Panda: admittance + differential IK on a 3-D reach with a 10-15 s human push"
description: >
  The paper's human-robot interaction test on a 7-joint arm. The admittance reshapes the
  minimum-jerk reach x_d(t) into x_r(t) from the human force; differential IK integrates q_r
  (redundancy resolved by a null-space pull to the start posture); the inner loop tracks q_r
  under the joint disturbance. Figures: the 3-D path, joint errors, torques against the
  Panda's limits, the arm's pose.

robot:
  type: franka_panda           # phrikit.robots.franka_panda(): end-effector at the Franka Hand's TCP

simulation:
  t_final: 20.0        # s
  dt: 1.0e-3           # s, fixed-step RK4, as the paper's runs
  metrics_window: 2.0  # s, Ema over the last 2 s, paper

initial_state:
  q0: [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]   # rad, the Panda's "home" keyframe (Menagerie)
  qdot0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]              # rad/s, at rest

reference:
  type: cartesian_admittance
  Md: [5.0, 5.0, 5.0]          # kg: light enough to guide by hand
  Cd: [60.0, 60.0, 60.0]       # N s/m: with Md and Gd, damping ratio about 0.95 (no overshoot on release)
  Gd: [200.0, 200.0, 200.0]    # N/m: an 8 N push moves x_r about 4 cm
  F_d: [0.0, 0.0, 0.0]         # N, free guidance, as the paper
  path:                        # x_d(t): minimum-jerk reach over the whole run (the paper's path spans its run too)
    type: minimum_jerk
    start: [0.554499, 0.0, 0.521102]   # m, FK(q0): the TCP at home
    goal: [0.45, 0.25, 0.40]           # m, down and to the left, in front of the robot
    duration: 20.0                     # s
  ik:                          # phrikit.interaction.DifferentialIK, its defaults spelled out
    gain: 50.0                 # 1/s, K of the closed-loop IK
    damping: 0.05              # m, damped least squares at a singularity
    threshold: 0.01            # m^3, manipulability below which damping engages (home: 0.08)
    stop: 1.0e-4               # m^3, manipulability at which the run stops as singular
    tolerance: 0.01            # m, largest |x_r - FK(q_r)| before the run stops
    posture: null              # null space pulled to q_r(0)
    posture_gain: 1.0          # 1/s
    orientation: false         # position task: the redundancy (7 joints, 3 coordinates) goes to the posture
    iterations: 20             # start-up Newton steps onto x_d(0) (zero here: the path starts at FK(q0))

interaction:
  disturbance:         # d(t) = 0.05 tau_max sin t on each joint (the paper: 10 sin t N m on a 2-link arm)
    type: sinusoid
    amplitude: [4.35, 4.35, 4.35, 4.35, 0.6, 0.6, 0.6]   # N m, 5 % of 87 / 12 N m
    omega: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]           # rad/s, paper
    phase: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]           # rad
    offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]          # N m
  human_force:         # F_h on the end-effector, 10 s to 15 s, paper; 3-D and sized for the Panda
    type: half_sine_pulse
    amplitude: [8.0, 0.0, -8.0]   # N, towards +x and down: 11 N peak
    t_start: 10.0                 # s, paper
    t_end: 15.0                   # s, paper

controllers:
  - type: ARINNSE
    name: ARINNSE
    ks: 50.0                 # N m s/rad: the paper's form; larger than its 20 for the Panda's gravity load
    kw: 1.0                  # paper
    kn: 1.0                  # paper
    xi: 50.0                 # 1/s
    eta: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]   # 1/s
    epsilon: 1.0e-3          # rad/s
    rbf:                     # RBFNetwork.grid default for n joints: 9 nodes on the diagonal of the 6n = 42-D input
      n_nodes: 9
      low: -2.0
      high: 2.0
      sigma: 3.0
      u_scale: 20.0          # N m
  - type: RISE
    name: RISE
    ks: 50.0                 # N m s/rad, as ARINNSE
    beta: 1.0                # N m/s
    xi: 50.0                 # 1/s
    eta: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]   # 1/s
  - type: PD
    name: PD
    kp: [400.0, 400.0, 400.0, 400.0, 100.0, 100.0, 100.0]   # N m/rad
    kd: [40.0, 40.0, 40.0, 40.0, 10.0, 10.0, 10.0]          # N m s/rad
