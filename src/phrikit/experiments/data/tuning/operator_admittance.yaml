# Tune the Cartesian admittance (Md, Cd, Gd) for the operator experiment (experiments/hri_operator.yaml:
# an impedance hand holds the end-effector and pulls toward its intent, which leaves x_d by 2.5 cm, here along
# +y: along +x, as in hri_operator, the workspace box (x <= 0.278 m, 1.2 mm from x_d(0)) stops the reference
# at once whatever the admittance, and the objective is flat in Md, Cd, Gd; the safety layer stays on).
# The objective weighs the human effort (RMS |F_h|, N) against how far the arm is from the intent (RMS
# |x - x_i|, m), over operators of different arm stiffness and damping, under the safety layer's limits
# (the layer keeps them on the reference; the penalty asks for 1 mm of the box to spare as well: x_r starts
# 1.2 mm inside it).
# Shortened so that a study takes minutes: the intent's excursion moved to 1-5 s, 6 s runs.
# Run: phrikit tune experiments/tuning/operator_admittance.yaml --out tuning/operator_admittance
# See docs/tuning.md.
name: operator_admittance
title: "Admittance Md, Cd, Gd tuned for the operator experiment: human effort against intent tracking"
base: ../hri_operator.yaml
set:
  simulation.t_final: 6.0                          # s
  interaction.operator.intent_offset.t_start: 1.0  # s: the intent leaves x_d by 2.5 cm from 1 s ...
  interaction.operator.intent_offset.t_end: 5.0    # s: ... to 5 s (a half-sine)
  interaction.operator.intent_offset.amplitude: [0.0, 0.025]  # m: along +y, inside the box (y <= 0.50 m)
parameters:                                        # one number for both axes each (a list takes it in every item)
  reference.Md: {bounds: [1.0, 50.0]}              # kg
  reference.Cd: {bounds: [1.0, 100.0]}             # N s/m
  reference.Gd: {bounds: [0.1, 50.0]}              # N/m
objective:
  terms:
    - {metric: human_effort, weight: 1.0}          # N: RMS |F_h|
    - {metric: intent_error, weight: 100.0}        # m: RMS |x - x_i|, 1 cm weighs as 1 N
  aggregate: mean
scenarios:
  factors:
    interaction.operator.stiffness: {uniform: [150.0, 600.0]}   # N/m, relaxed to moderate arms
    interaction.operator.damping: {uniform: [15.0, 40.0]}       # N s/m
  design: lhs
  samples: 4
  seed: 0
held_out: {samples: 4, seed: 1}
constraints:
  safety: {margin: {box: 0.001}, weight: 1.0e6}    # m: the reference kept 1 mm inside the box
method: lbfgs
budget: 24
starts: 3                                          # the base values, then 2 Latin-hypercube points
batch: 4
