# A 2 s joint-space hold of the FR3 at franky-sim's start pose, ARINNSE and PD + gravity (tests/test_franka.py).
# Units: SI (rad, N m, s).
name: fr3_hold
title: "FR3: hold the start pose (joint space)"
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
  type: joint
  trajectory:
    type: constant
    level: [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]
interaction:
  disturbance: null
  human_force: null
controllers:
  - type: ARINNSE
    name: ARINNSE
    ks: 20.0                 # N m s/rad
    kw: 1.0
    kn: 1.0
    xi: 20.0                 # 1/s
    eta: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    epsilon: 1.0e-3
    rbf: {n_nodes: 9, low: -2.0, high: 2.0, sigma: 3.0, u_scale: 5.0}
  - type: PD
    name: PD
    kp: [200.0, 200.0, 200.0, 200.0, 50.0, 50.0, 50.0]   # N m/rad
    kd: [20.0, 20.0, 20.0, 20.0, 5.0, 5.0, 5.0]          # N m s/rad
