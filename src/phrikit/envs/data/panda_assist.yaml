# The experiment behind phrikit/PandaAssist-v0 (docs/envs.md): the Panda of panda_hri.yaml (its arm,
# joint disturbance and PD + gravity gains) holding its home posture (a joint reference: no admittance,
# no differential IK) while an impedance operator (docs/model.md section 11) pulls its TCP toward an
# intent 3 cm away for 0.8 s; the environment's action is a residual joint torque that can assist the
# operator. One second per episode.
# Units: SI (rad, m, N, N m, kg, s).

name: panda_assist
title: "PandaAssist-v0: an operator pulls the Panda's TCP 3 cm for 0.8 s; a residual torque may assist"
description: >
  The Panda holds q0 under PD + gravity; a simulated operator pulls its TCP toward a point 3 cm
  along +x and -z (0.1 s to 0.9 s); the policy adds a residual torque on each joint every 10 ms.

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
  type: joint                  # the robot holds its posture: q_r = q0 (position control, no admittance)
  trajectory:
    type: constant
    level: [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]   # rad, initial_state.q0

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
    intent:                    # the hand's resting point: the TCP at home (FK(q0)) ...
      type: constant
      level: [0.554499, 0.0, 0.521102]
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
