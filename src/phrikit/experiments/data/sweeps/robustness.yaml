# The robustness study Chen et al. (2025) defer: ARINNSE against RISE and SMC on the Section 4.2 task
# (Cartesian admittance on the minimum-jerk path, joint disturbance, human push), every controller on
# the same 10,000 samples (paired). Run: phrikit sweep experiments/sweeps/robustness.yaml --out sweeps/robustness
# then: phrikit sweep report sweeps/robustness/sweep.sqlite. See docs/sweeps.md and the README's summary.
name: robustness
title: "Robustness of ARINNSE, RISE and SMC on the Section 4.2 task"
description: >
  Model parameters +/-20 % (b1) and -20 % to +60 % (b2, b3: model error plus a payload at the
  distal link; the paper's lumped two-link model has no separate payload key), controller gains
  +/-50 %, disturbance amplitude 0-20 N m, human-force amplitude 0-0.1 N and window (start 5-12 s, end 13-18 s), admittance
  parameters +/-50 %. The first 20 s of the move. Latin hypercube, 10,000 samples, seed 0.
base: paper_hri
controllers:
  - ARINNSE                       # the paper's Section 4.2 gains (experiments/paper_hri.yaml)
  - type: RISE                    # the paper gives no Section 4.2 RISE: ARINNSE's RISE part (ks, xi, eta)
    name: RISE
    ks: 100.0
    beta: 5.8                     # N m, beta_c1 of Section 4.1
    xi: 100.0
    eta: [1.5, 1.5]
  - type: SMC                     # Section 4.1's SMC (exact model of the nominal arm)
    name: SMC
    lam: [5.0, 5.0]
    beta: 1.5
    boundary_layer: 0.0
set:
  simulation.t_final: 20.0     # s: the first 20 s of the 30 s minimum-jerk move (push inside), to fit one machine
factors:
  robot.b1: {relative: 20}                             # kg m^2
  robot.b2: {uniform: [0.1568, 0.3136]}                # kg m^2: 0.196 -20 % .. +60 %
  robot.b3: {uniform: [0.1936, 0.3872]}                # kg m^2: 0.242 -20 % .. +60 %
  controllers[*].ks: {relative: 50}                    # ARINNSE, RISE
  controllers[*].xi: {relative: 50}                    # ARINNSE, RISE
  controllers[*].beta: {relative: 50}                  # RISE, SMC
  controllers[SMC].lam: {relative: 50}
  interaction.disturbance.amplitude: {uniform: [0.0, 20.0]}   # N m, both joints
  interaction.human_force.amplitude[0]: {uniform: [0.0, 0.1]} # N along x
  interaction.human_force.t_start: {uniform: [5.0, 12.0]}     # s
  interaction.human_force.t_end: {uniform: [13.0, 18.0]}      # s
  reference.Md: {relative: 50}                         # kg
  reference.Cd: {relative: 50}                         # N s/m
  reference.Gd: {relative: 50}                         # N/m
design: lhs
samples: 10000
seed: 0
chunk: 250
