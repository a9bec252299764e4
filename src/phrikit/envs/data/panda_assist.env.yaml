# phrikit/PandaAssist-v0 (docs/envs.md): the Panda holding its posture while an impedance operator pulls
# its TCP; the policy adds a residual joint torque every 10 ms (10 RK4 steps). Units: SI (s, m, N, N m).
id: phrikit/PandaAssist-v0
experiment: panda_assist.yaml
controller: PD
control_period: 0.01              # s
action:
  type: residual                  # N m, one per joint, added to PD's U
  low: [-10.0, -10.0, -10.0, -10.0, -2.0, -2.0, -2.0]
  high: [10.0, 10.0, 10.0, 10.0, 2.0, 2.0, 2.0]
observation: [e, qdot, F_h, phase]   # rad, rad/s, N, 1: 18 numbers
reward:                           # -0.01 s * (|F_h|^2 + 1e4 |x - x_i|^2): the operator's effort, intent tracking
  F_h: 1.0
  intent_error: 1.0e4
randomize:
  interaction.operator.stiffness: [0.5, 2.0]
  interaction.operator.intent_offset.amplitude: [0.2, 1.0]
failure_penalty: 10.0
compact: true                     # one copy of the Panda's loop: 9 s to compile instead of 14 s here
