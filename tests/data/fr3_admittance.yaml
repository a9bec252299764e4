# A 2 s task-space admittance of the FR3 holding its start pose, with an emergency stop (tests/test_franka.py).
# Units: SI (m, N, N s/m, N/m, kg, s).
name: fr3_admittance
title: "FR3: Cartesian admittance at the start pose, emergency stop at 40 N"
robot:
  type: franka_fr3
simulation:
  t_final: 2.0
  dt: 1.0e-3
  metrics_window: 1.0
initial_state:
  q0: [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]   # rad, franky-sim's default start
  qdot0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  type: cartesian_admittance
  Md: [5.0, 5.0, 5.0]          # kg
  Cd: [60.0, 60.0, 60.0]       # N s/m, damping ratio about 0.95
  Gd: [200.0, 200.0, 200.0]    # N/m: a 15 N push moves x_r up to 7.5 cm at rest
  F_d: [0.0, 0.0, 0.0]
  path:
    type: constant
    level: [0.554434, 0.0, 0.521406]   # m, FK(q0)
  ik:
    gain: 50.0
    damping: 0.05
    threshold: 0.01
    stop: 1.0e-4
    tolerance: 0.01
    posture: null
    posture_gain: 1.0
    orientation: false
    iterations: 20
  emergency_stop:
    F_stop: 40.0       # N
    F_release: 10.0    # N
    T_stop: 0.1        # s
interaction:
  disturbance: null
  human_force: null
controllers:
  - type: ARINNSE
    name: ARINNSE
    ks: 20.0
    kw: 1.0
    kn: 1.0
    xi: 20.0
    eta: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    epsilon: 1.0e-3
    rbf: {n_nodes: 9, low: -2.0, high: 2.0, sigma: 3.0, u_scale: 5.0}
