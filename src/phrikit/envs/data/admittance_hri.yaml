# The experiment behind phrikit/AdmittanceHRI-v0 (docs/envs.md): hri_operator.yaml (the paper's
# Section 4.2 arm, path, admittance, ARINNSE gains, an impedance operator, the safety layer) cut to a
# 4 s episode whose operator intent leaves x_d early (0.5 s to 3.5 s), with the variable admittance of
# Lecours et al. (2012) in the chain: the environment's action sets its damping ratio each control
# period, and the safety layer after it filters the result. Units: SI (rad, m, N, N m, kg, s).

name: admittance_hri
title: "AdmittanceHRI-v0: a 4 s pull of an impedance operator, variable damping, safety layer on"
description: >
  hri_operator.yaml in a 4 s episode: the operator's intent leaves x_d by up to 2.5 cm along x from
  0.5 s to 3.5 s; the policy sets the admittance's damping ratio (VariableAdmittance with
  min_ratio = max_ratio) every 10 ms.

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
  t_final: 4.0         # s, one episode (the environment's horizon)
  dt: 1.0e-3           # s, fixed-step RK4 over plant, admittance and controller states, model.md sec. 8
  metrics_window: 1.0  # s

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
  variable_admittance: # phrikit.interaction.VariableAdmittance: the action sets min_ratio = max_ratio
    acceleration: 0.1          # m/s^2 (unused while min_ratio = max_ratio)
    min_ratio: 0.2
    max_ratio: 2.0
  safety:              # phrikit.safety.SafetyLayer, docs/model.md sec. 12: limits on the reference
    speed_limit: 0.25          # m/s, the reduced speed of ISO 10218-1 hand guiding
    power_limit: null          # W, on F_h . xdot_r: off (the operator's power here is below 0.01 W)
    energy_limit: null         # J, arm kinetic energy along the motion: off (below 1e-4 J here); each
                               # limit adds barrier rows, and the QP's cost grows with their pairs
    payload: 0.0               # kg, nothing carried
    box_lower: [0.20, 0.35]    # m, workspace box on x_r: the path stays inside it ...
    box_upper: [0.278, 0.50]   # m, ... but the operator's intent (x up to 0.282 m at 15 s) does not
    use_arm_limits: true       # the two-link arm states no joint limits
    alpha_velocity: 20.0       # 1/s, velocity barriers: dh/dt >= -alpha_velocity h
    alpha1: 5.0                # 1/s, box barrier h2 = hdot + alpha1 h
    alpha2: 20.0               # 1/s, and dh2/dt >= -alpha2 h2

interaction:
  disturbance:         # f_d(t) = d(t) = [10 sin t, 10 sin t] N m on the joints, whole run, paper
    type: sinusoid
    amplitude: [10.0, 10.0]    # N m
    omega: [1.0, 1.0]          # rad/s
    phase: [0.0, 0.0]          # rad
    offset: [0.0, 0.0]         # N m
  human_force: null     # no scripted force: the operator's force comes out of the coupled state
  operator:             # docs/model.md section 11; typical values, not a standard
    type: impedance
    mass: 1.5                  # kg, effective hand/arm mass (1-3 kg typical)
    damping: 25.0              # N s/m, arm endpoint damping (10-60 typical)
    stiffness: 300.0           # N/m, relaxed arm endpoint stiffness (100-1000 relaxed, kN/m stiffened)
    grasp_stiffness: 2.0e4     # N/m, grip; |lambda| dt = 0.12 at dt = 1e-3 (limit 0.3)
    grasp_damping: 150.0       # N s/m, grip
    intent: null               # the intended path is reference.path (x_d) ...
    intent_offset:             # ... plus this offset, m
      type: half_sine_pulse
      amplitude: [0.025, 0.0]  # m, 2.5 cm along +x at the peak
      t_start: 0.5             # s
      t_end: 3.5               # s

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
