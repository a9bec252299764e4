# phrikit/ResidualTracking-v0 (docs/envs.md): the paper's ARINNSE on q_d = [sin t, cos t]; the policy adds
# a residual joint torque to U every 10 ms (10 RK4 steps). Units: SI (s, rad, N m).
id: phrikit/ResidualTracking-v0
experiment: residual_tracking.yaml
controller: ARINNSE
control_period: 0.01              # s
action:
  type: residual                  # N m, one per joint, added to ARINNSE's U
  low: [-5.0, -5.0]
  high: [5.0, 5.0]
observation: [e, edot, q_r, qdot_r, U, phase]   # rad, rad/s, rad, rad/s, N m, 1: 11 numbers
reward:                           # -0.01 s * (1e2 |e|^2 + 1e-4 |U|^2): E2a[e] and E2a[U] per step
  e: 100.0
  U: 1.0e-4
failure_penalty: 10.0
