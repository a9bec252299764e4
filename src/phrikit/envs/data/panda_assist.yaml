# The experiment behind phrikit/PandaAssist-v0 (docs/envs.md): panda_hri.yaml (the Panda, Cartesian
# admittance with differential IK, the minimum-jerk reach, the joint disturbance) in a 1 s episode,
# with an impedance operator (docs/model.md section 11) whose intent leaves the path by up to 3 cm
# instead of the scripted push, the variable admittance whose damping ratio the action sets, and
# PD + gravity as the inner loop (the Panda's cheapest law to compile; the reach is slow).
# Units: SI (rad, m, N, N m, kg, s).

name: panda_assist
title: "PandaAssist-v0: an impedance operator guides the Panda for 1 s, variable damping"
description: >
  panda_hri.yaml with a simulated operator whose intent leaves the reach by 3 cm along +x and -z
  (0.1 s to 0.9 s); the policy sets the admittance's damping ratio every 10 ms.

robot:
  type: franka_panda           # phrikit.robots.franka_panda(): end-effector at the Franka Hand's TCP

simulation:
  t_final: 1.0         # s, one episode (the environment's horizon)
  dt: 1.0e-3           # s, fixed-step RK4, as the paper's runs
  metrics_window: 0.5  # s

initial_state:
  q0: [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]   # rad, the Panda's "home" keyframe (Menagerie)
  qdot0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]              # rad/s, at rest

reference:
  type: cartesian_admittance
  Md: [5.0, 5.0, 5.0]          # kg: light enough to guide by hand
  Cd: [60.0, 60.0, 60.0]       # N s/m: with Md and Gd, damping ratio about 0.95 (no overshoot on release)
  Gd: [200.0, 200.0, 200.0]    # N/m: an 8 N push moves x_r about 4 cm
  F_d: [0.0, 0.0, 0.0]         # N, free guidance, as the paper
  path:                        # x_d(t): minimum-jerk reach over the whole run (the paper's path spans its run too)
    type: minimum_jerk
    start: [0.554499, 0.0, 0.521102]   # m, FK(q0): the TCP at home
    goal: [0.45, 0.25, 0.40]           # m, down and to the left, in front of the robot
    duration: 20.0                     # s
  variable_admittance:         # phrikit.interaction.VariableAdmittance: the action sets min_ratio = max_ratio
    acceleration: 0.1
    min_ratio: 0.2
    max_ratio: 2.0
  ik:                          # phrikit.interaction.DifferentialIK, its defaults spelled out
    gain: 50.0                 # 1/s, K of the closed-loop IK
    damping: 0.05              # m, damped least squares at a singularity
    threshold: 0.01            # m^3, manipulability below which damping engages (home: 0.08)
    stop: 1.0e-4               # m^3, manipulability at which the run stops as singular
    tolerance: 0.01            # m, largest |x_r - FK(q_r)| before the run stops
    posture: null              # null space pulled to q_r(0)
    posture_gain: 1.0          # 1/s
    orientation: false         # position task: the redundancy (7 joints, 3 coordinates) goes to the posture
    iterations: 0              # start-up Newton steps onto x_d(0): none, the path starts at FK(q0)

interaction:
  disturbance:         # d(t) = 0.05 tau_max sin t on each joint (the paper: 10 sin t N m on a 2-link arm)
    type: sinusoid
    amplitude: [4.35, 4.35, 4.35, 4.35, 0.6, 0.6, 0.6]   # N m, 5 % of 87 / 12 N m
    omega: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]           # rad/s, paper
    phase: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]           # rad
    offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]          # N m
  human_force: null    # the operator's force comes out of the coupled state
  operator:            # docs/model.md section 11; typical values, not a standard
    type: impedance
    mass: 1.5                  # kg
    damping: 25.0              # N s/m
    stiffness: 300.0           # N/m
    grasp_stiffness: 2.0e4     # N/m
    grasp_damping: 150.0       # N s/m
    intent: null               # reference.path ...
    intent_offset:             # ... plus this offset, m
      type: half_sine_pulse
      amplitude: [0.03, 0.0, -0.03]
      t_start: 0.1             # s
      t_end: 0.9               # s

controllers:
  - type: PD
    name: PD
    kp: [400.0, 400.0, 400.0, 400.0, 100.0, 100.0, 100.0]   # N m/rad
    kd: [40.0, 40.0, 40.0, 40.0, 10.0, 10.0, 10.0]          # N m s/rad
