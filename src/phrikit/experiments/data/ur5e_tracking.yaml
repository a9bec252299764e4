# Section 4.1 of Chen et al. (Electronics 2025, 14(24), 4862) transplanted to a Universal Robots UR5e:
# joint-space sinusoidal tracking without admittance; SMC (with the arm's own model), RISE and
# ARINNSE compared. The arm is phrikit's inertial-only UR5e (src/phrikit/robots/models/ur5e.xml,
# from MuJoCo Menagerie; torque limits 150/150/150/28/28/28 N m). "paper" marks a value taken from
# the paper's Section 4.1; every other value is phrikit's choice for the UR5e, with its reason.
# Units: SI throughout (rad, N m, s).

name: ur5e_tracking
title: "UR5e: joint-space tracking of q_d = home + 0.3 sin(t + phi_i), SMC vs RISE vs ARINNSE"
description: >
  The paper's tracking test on a 6-joint arm: each joint follows a sinusoid of 0.3 rad about the
  UR5e's home configuration (phases staggered so the joints do not move in step), from rest at
  home. Metrics per joint (E2a[e], Ema, E2a[U]); figures: joint errors, torques against the
  UR5e's limits, the end-effector path and the arm's pose.

robot:
  type: ur5e                   # phrikit.robots.ur5e(): end-effector at the tool flange

simulation:
  t_final: 20.0        # s, paper
  dt: 1.0e-3           # s, fixed-step RK4, as the paper's runs
  metrics_window: 5.0  # s, Ema over the last 5 s, paper

initial_state:
  # q(0) = q_d(0) = home + 0.3 sin(phase), as the paper starts on its path (home: Menagerie's keyframe)
  q0: [-1.5708, -1.426972, 1.823241, -1.271552, -1.298011, 0.179542]   # rad
  qdot0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # rad/s, at rest, as the paper (so e_dot(0) = -qdot_d(0))

reference:
  type: joint
  trajectory:          # q_d(t) = offset + amplitude sin(omega t + phase)
    type: sinusoid
    amplitude: [0.3, 0.3, 0.3, 0.3, 0.3, 0.3]     # rad: a third of the paper's 1 rad, inside the UR5e's workspace
    omega: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]         # rad/s, paper
    phase: [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]         # rad, staggered
    offset: [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]   # rad, home

interaction:
  disturbance: null
  human_force: null

controllers:
  - type: SMC
    name: SMC
    lam: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]   # 1/s, paper
    beta: 1.5                              # N m, paper
    boundary_layer: 0.05                   # rad/s: a thin saturation, since the pure sign is ill-posed under continuous RK4
  - type: RISE
    name: RISE
    ks: 50.0                 # N m s/rad: the paper's form; larger than its 20 for the UR5e's gravity load
    beta: 1.0                # N m/s
    xi: 50.0                 # 1/s
    eta: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]   # 1/s
  - type: ARINNSE
    name: ARINNSE
    ks: 50.0                 # N m s/rad, as RISE
    kw: 1.0                  # paper
    kn: 1.0                  # paper
    xi: 50.0                 # 1/s
    eta: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]   # 1/s
    epsilon: 1.0e-3          # rad/s
    rbf:                     # RBFNetwork.grid default for n joints: 9 nodes on the diagonal of the 6n = 36-D input
      n_nodes: 9
      low: -2.0
      high: 2.0
      sigma: 3.0
      u_scale: 20.0          # N m
