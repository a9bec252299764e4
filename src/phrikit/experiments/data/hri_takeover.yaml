# Cooperation modes with takeover and an emergency stop (phrikit issue #12, docs/model.md section 13)
# in the two-link HRI setting of Section 4.2 of Chen et al., "Human-Robot Interaction for a
# Manipulator Based on a Neural Adaptive RISE Controller Using Admittance Model", Electronics 2025,
# 14(24), 4862: the paper's arm, path, admittance, disturbance and ARINNSE gains (copied from
# paper_hri.yaml), with a scripted force that rises above and falls below the thresholds, so the
# run visits every mode and the stop and is released from each.
# "paper" marks a value the paper states; "model.md sec. 8" a default for what it leaves open;
# "sec. 13" a choice of this experiment (the paper has one mode and no stop).
# Units: SI throughout (rad, m, N, N m, kg, s).

name: hri_takeover
title: "Takeover: autonomous, assistive and manual modes and an emergency stop switched on |F_h|"
description: >
  The paper's HRI run with the cooperation-mode stage and the emergency stop on the admittance's
  reference acceleration. Autonomous (stiff tracking of x_d) by default; a push above F_assist
  switches to the paper's admittance (assistive), above F_manual to hand-guiding (manual, no pull
  to x_d); a quiet hand (|F_h| <= F_release for T_dwell) hands back to autonomous. The third push
  crosses F_stop: the reference is braked to rest and held until |F_h| <= the stop's release.
  Four pushes along -x (towards the base: the path ends near the arm's reach): assistive,
  takeover, stop, and one that stays between the thresholds and switches nothing.

robot:
  type: two_link
  b1: 3.473            # kg m^2, paper
  b2: 0.196            # kg m^2, paper
  b3: 0.242            # kg m^2, paper
  g: 9.8               # m/s^2, paper
  l1: 0.26             # m, model.md sec. 8: the only pair with Psi([0.5, 0.9]) = x_d(0) to 2e-5 m
  l2: 0.286            # m, model.md sec. 8
  singularity_margin: 0.01   # smallest |sin q2| of an inverse-kinematics solution

simulation:
  t_final: 30.0        # s, the minimum-jerk move lasts T = 30 s, paper
  dt: 1.0e-3           # s, fixed-step RK4 over plant, admittance and controller states, model.md sec. 8
  metrics_window: 2.0  # s, Ema is the max |e| over the last 2 s, paper

initial_state:
  q0: [0.5, 0.9]       # rad, paper
  qdot0: [0.0, 0.0]    # rad/s, model.md sec. 8 (not stated; the path starts at rest)

reference:
  type: cartesian_admittance   # Md (xddot_r - xddot_d) + Cd (xdot_r - xdot_d) + Gd (x_r - x_d) = F_h - F_d
  Md: [10.0, 10.0]     # kg, diag(10, 10), paper
  Cd: [10.0, 10.0]     # N s/m, diag(10, 10), paper
  Gd: [1.0, 1.0]       # N/m, diag(1, 1), paper
  F_d: [0.0, 0.0]      # N, desired contact force: free guidance, model.md sec. 8
  path:                # x_d(t), m: the paper's minimum-jerk polynomials, ascending powers of t (s)
    type: polynomial
    coefficients:
      #   t^0      t^1  t^2  t^3          t^4          t^5
      - [0.2768,   0.0, 0.0, -1.4795e-5,  7.3975e-7,  -9.8634e-9]   # x_d1, paper
      - [0.4065,   0.0, 0.0,  2.1242e-5, -1.0621e-6,   1.4162e-8]   # x_d2, paper
  modes:               # phrikit.interaction.CooperationModes, sec. 13
    F_assist: 0.02     # N, autonomous -> assistive (the paper's 0.05 N push is above it)
    F_manual: 0.06     # N, -> manual (takeover)
    F_release: 0.01    # N, quiet hand
    T_dwell: 1.0       # s, quiet this long -> back to autonomous
    T_blend: 0.5       # s, the laws' accelerations blended over this after a switch
    omega: 5.0         # rad/s, autonomous law: critically damped at this bandwidth
  emergency_stop:      # phrikit.safety.EmergencyStop, sec. 13
    F_stop: 0.2        # N, activation
    F_release: 0.05    # N, release (hysteresis)
    T_stop: 0.2        # s, braking time constant: xddot_r = -xdot_r / T_stop
    T_dwell: 0.0       # s, released at the first sample at or below F_release

interaction:
  disturbance:         # f_d(t) = d(t) = [10 sin t, 10 sin t] N m on the joints, whole run, paper
    type: sinusoid
    amplitude: [10.0, 10.0]    # N m
    omega: [1.0, 1.0]          # rad/s
    phase: [0.0, 0.0]          # rad
    offset: [0.0, 0.0]         # N m
  human_force:         # F_h on the end-effector, N: four half-sine pushes along -x, sec. 13
    type: half_sine_pulses     # sum of amplitudes[i] sin(pi (t - t_starts[i]) / (t_ends[i] - t_starts[i]))
    amplitudes:                # N, peak of each push
      - [-0.04, 0.0]           # above F_assist, below F_manual: assistive
      - [-0.12, 0.0]           # above F_manual: takeover (manual)
      - [-0.30, 0.0]           # above F_stop: emergency stop (and manual)
      - [-0.015, 0.0]          # between F_release and F_assist: nothing switches
    t_starts: [3.0, 9.0, 16.0, 24.0]   # s
    t_ends: [6.0, 13.0, 20.0, 27.0]    # s

controllers:
  - type: ARINNSE      # the paper's controller, Section 3, Section 4.2 gains
    name: ARINNSE
    ks: 100.0                # paper
    kw: 1.0                  # paper
    kn: 1.0                  # paper
    xi: 100.0                # 1/s, paper
    eta: [1.5, 1.5]          # 1/s, paper
    epsilon: 1.0e-3          # rad/s, dead zone of beta (30), model.md sec. 8 (not stated in the paper)
    rbf:                     # model.md sec. 8: the paper gives no RBF design; phrikit's RBFNetwork.grid default
      n_nodes: 9             # Gaussian nodes, centres on the diagonal of the scaled input cube
      low: -2.0              # first centre level (scaled input units)
      high: 2.0              # last centre level
      sigma: 3.0             # common width (scaled input units)
      u_scale: 20.0          # N m, divisor of the U entries of alpha = [q, qdot, q_r, qdot_r, qddot_r, U]
