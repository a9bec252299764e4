# phrikit/AdmittanceHRI-v0 (docs/envs.md): the two-link arm held by an impedance operator; the policy
# sets the variable admittance's damping ratio every 10 ms (10 RK4 steps of the closed loop).
# Units: SI (s, m, N).
id: phrikit/AdmittanceHRI-v0
experiment: admittance_hri.yaml   # the paper's HRI task with an operator, 4 s, safety layer on
controller: ARINNSE
control_period: 0.01              # s: 100 Hz, 10 steps of simulation.dt = 1 ms
action:
  type: damping                   # lambda: the admittance's damping is lambda Cd
  low: [0.1]
  high: [3.0]
observation: [x_error, xdot, x_r_error, F_h, phase]   # m, m/s, m, N, 1: 9 numbers
reward:                           # -0.01 s * (|F_h|^2 + 1e4 |x - x_i|^2): effort, and intent tracking in cm
  F_h: 1.0
  intent_error: 1.0e4
randomize:                        # a different operator each episode: held-out ones come from other seeds
  interaction.operator.stiffness: [0.5, 2.0]
  interaction.operator.damping: [0.5, 2.0]
  interaction.operator.intent_offset.amplitude: [0.2, 1.0]
failure_penalty: 10.0
