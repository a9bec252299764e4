# Tune ARINNSE and RISE on the paper's Section 4.2 task (Cartesian admittance on the minimum-jerk path, joint
# disturbance, human push) over the robustness sweep's model and disturbance factors, each controller on the
# same scenarios (common random numbers), compared on a held-out set drawn with another seed.
# Run: phrikit tune experiments/tuning/section42.yaml --out tuning/section42 [--method adam|lbfgs|optuna|cmaes]
# See docs/tuning.md. Shortened so that the study takes minutes on a 2-core machine: the first 6 s of the
# 30 s move (about one period of the 1 rad/s joint disturbance; the push at 10-15 s is outside it).
name: section42
title: "ARINNSE and RISE tuned on the Section 4.2 task"
base: ../paper_hri.yaml
controllers:
  - ARINNSE                       # the paper's Section 4.2 gains: the starting point
  - type: RISE                    # as in experiments/sweeps/robustness.yaml
    name: RISE
    ks: 100.0
    beta: 5.8
    xi: 100.0
    eta: [1.5, 1.5]
set:
  simulation.t_final: 6.0         # s
parameters:                       # log transform: the optimiser moves in log(gain) between the bounds
  controllers[*].ks: {bounds: [5.0, 500.0]}      # N m s/rad
  controllers[*].xi: {bounds: [5.0, 500.0]}      # 1/s
  controllers[RISE].beta: {bounds: [0.1, 50.0]}  # N m/s
  controllers[ARINNSE].kn: {bounds: [0.01, 100.0]}
objective:
  terms:
    - {metric: E2a_e, weight: 1.0}     # rad, summed over the joints
    - {metric: E2a_U, weight: 1.0e-4}  # N m: a small price on effort
  aggregate: mean
scenarios:                        # a subset of experiments/sweeps/robustness.yaml's factors
  factors:
    robot.b1: {relative: 20}                                   # kg m^2
    robot.b2: {uniform: [0.1568, 0.3136]}                      # kg m^2
    robot.b3: {uniform: [0.1936, 0.3872]}                      # kg m^2
    interaction.disturbance.amplitude: {uniform: [0.0, 20.0]}  # N m
  design: lhs
  samples: 8
  seed: 0
held_out: {samples: 8, seed: 1}   # as many as the training set: the same compiled program evaluates both
constraints:
  torque_limit: {limit: 200.0, margin: 0.1, weight: 100.0}     # N m per joint
method: lbfgs                     # L-BFGS-B in the box: ks and xi end on a bound in the benchmark's 2 s problem
budget: 32                        # gradient evaluations per controller, the starts' screening included
starts: 4                         # the paper's gains, then 3 Latin-hypercube points
learning_rate: 0.1
batch: 16
