# phrikit/PandaAssist-v0 (docs/envs.md): the Panda guided by an impedance operator; the policy sets the
# admittance's damping ratio every 10 ms (10 RK4 steps). Units: SI (s, m, N).
id: phrikit/PandaAssist-v0
experiment: panda_assist.yaml
controller: PD
control_period: 0.01              # s
action:
  type: damping
  low: [0.1]
  high: [3.0]
observation: [x_error, xdot, x_r_error, F_h, phase]   # 13 numbers
reward:
  F_h: 1.0
  intent_error: 1.0e4
randomize:
  interaction.operator.stiffness: [0.5, 2.0]
  interaction.operator.intent_offset.amplitude: [0.2, 1.0]
failure_penalty: 10.0
