# The experiment behind phrikit/ResidualTracking-v0 (docs/envs.md): paper_tracking.yaml (Section 4.1
# of Chen et al. 2025: q_d = [sin t, cos t], no interaction) with the paper's controller ARINNSE only,
# in a 2 s episode; the environment's action is a residual joint torque added to ARINNSE's U.
# Units: SI (rad, rad/s, N m, kg m^2, s).

name: residual_tracking
title: "ResidualTracking-v0: ARINNSE on q_d = [sin t, cos t] plus a residual torque, 2 s"
description: >
  Ideal conditions without external interaction: no admittance (q_r = q_d),
  no disturbance, no human force. Metrics E2a[e], Ema and E2a[U] per joint
  over [0, Tf] (Tables 1 and 2 of the paper); Figures 5-10.

robot:
  type: two_link
  b1: 3.473            # kg m^2, paper
  b2: 0.196            # kg m^2, paper
  b3: 0.242            # kg m^2, paper
  g: 9.8               # m/s^2, paper
  l1: 0.26             # m, model.md sec. 8 (paper gives no link lengths; unused without a Cartesian loop)
  l2: 0.286            # m, model.md sec. 8
  singularity_margin: 0.01   # smallest |sin q2| of an inverse-kinematics solution (unused here)

simulation:
  t_final: 2.0         # s, one episode (the environment's horizon)
  dt: 1.0e-3           # s, fixed-step RK4 over plant and controller states together, model.md sec. 8
  metrics_window: 1.0  # s

initial_state:
  q0: [0.0, 1.0]       # rad, paper
  qdot0: [0.0, 0.0]    # rad/s, model.md sec. 8 (not stated in the paper; note qdot_d(0) = [1, 0])

reference:
  type: joint          # no admittance: q_r = q_d
  trajectory:
    type: sinusoid     # offset + amplitude * sin(omega t + phase)
    amplitude: [1.0, 1.0]                # rad
    omega: [1.0, 1.0]                    # rad/s
    phase: [0.0, 1.5707963267948966]     # rad: [sin t, cos t] = [sin t, sin(t + pi/2)]
    offset: [0.0, 0.0]                   # rad

interaction:
  disturbance: null    # f_d = 0, "ideal conditions without external interaction", model.md sec. 8
  human_force: null    # no human force in Section 4.1

controllers:
  - type: ARINNSE      # the paper's controller, Section 3
    name: ARINNSE
    ks: 20.0                 # paper
    kw: 1.0                  # paper
    kn: 1.0                  # paper
    xi: 20.0                 # 1/s, paper
    eta: [1.5, 1.5]          # 1/s, paper
    epsilon: 1.0e-3          # rad/s, dead zone of beta (30), model.md sec. 8 (not stated in the paper)
    rbf:                     # model.md sec. 8: the paper gives no RBF design; phrikit's RBFNetwork.grid default
      n_nodes: 9             # Gaussian nodes, centres on the diagonal of the scaled input cube
      low: -2.0              # first centre level (scaled input units)
      high: 2.0              # last centre level
      sigma: 3.0             # common width (scaled input units)
      u_scale: 20.0          # N m, divisor of the U entries of alpha = [q, qdot, q_r, qdot_r, qddot_r, U]
