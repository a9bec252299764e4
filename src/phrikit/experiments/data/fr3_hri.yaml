# The FR3 as phrikit would drive it over libfranka: hand guiding with the Franka Hand as a rigid
# load, a simulated operator's hand on the TCP, task-space admittance with the safety layer, and
# ARINNSE on the 1 kHz digital loop with libfranka's torque and torque-rate limits. The arm's dry
# joint friction (the FR3 file's frictionloss, 0.25-1.14 N m) acts on the plant only, unknown to
# the controller, as on the real arm.
# The arm is phrikit's inertial-only FR3 (src/phrikit/robots/models/franka_fr3.xml, from MuJoCo
# Menagerie; its header lists every value and its source). "libfranka" marks a value from
# libfranka / the Franka Control Interface documentation; every other value is phrikit's choice,
# with its reason. Units: SI throughout (rad, m, N, N m, kg, s).

name: fr3_hri
title: "FR3 with its hand: operator-guided admittance, safety layer, ARINNSE on the 1 kHz loop, friction on"
description: >
  An impedance operator holds the FR3's TCP and pulls 4 cm along +y and back over 2-6 s, while
  the desired path holds the home pose. The Cartesian admittance yields to the measured force,
  the safety layer caps the reference's speed and keeps it in a box, differential IK gives q_r,
  and ARINNSE tracks it on the 1 kHz digital loop through libfranka's torque and torque-rate
  limits, against the joints' dry friction.

robot:
  type: franka_fr3             # phrikit.robots.franka_fr3(): 7 joints, the Franka Hand welded (0.73 kg), TCP
  frictionloss: model          # the file's dry friction in the plant (regularised Coulomb, v_s = 0.01 rad/s)

simulation:
  t_final: 8.0         # s: the operator's pull (2-6 s) and 2 s of settling
  dt: 1.0e-3           # s, the plant's RK4 step: one step per period of the 1 kHz loop
  metrics_window: 2.0  # s, Ema over the last 2 s, as the paper

initial_state:
  q0: [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]   # rad, the FR3's "home" keyframe (Menagerie)
  qdot0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]              # rad/s, at rest

reference:
  type: cartesian_admittance
  Md: [5.0, 5.0, 5.0]          # kg: light enough to guide by hand
  Cd: [60.0, 60.0, 60.0]       # N s/m: with Md and Gd, damping ratio about 0.95 (no overshoot on release)
  Gd: [200.0, 200.0, 200.0]    # N/m: a 8 N pull moves x_r about 4 cm
  F_d: [0.0, 0.0, 0.0]         # N, free guidance
  path:                        # x_d(t): hold the home pose (the operator moves the arm, not the path)
    type: constant
    level: [0.554499, 0.0, 0.521102]   # m, FK(q0): the TCP at home
  ik:                          # phrikit.interaction.DifferentialIK, its defaults spelled out
    gain: 50.0                 # 1/s, K of the closed-loop IK
    damping: 0.05              # m, damped least squares at a singularity
    threshold: 0.01            # m^3, manipulability below which damping engages (home: about 0.08)
    stop: 1.0e-4               # m^3, manipulability at which the run stops as singular
    tolerance: 0.01            # m, largest |x_r - FK(q_r)| before the run stops
    posture: null              # null space pulled to q_r(0)
    posture_gain: 1.0          # 1/s
    orientation: false         # position task: the redundancy goes to the posture
    iterations: 20             # start-up Newton steps onto x_d(0) (zero here: the path starts at FK(q0))
  safety:                      # phrikit.safety.SafetyLayer, docs/model.md sec. 12: limits on the reference
    speed_limit: 0.25          # m/s, the reduced speed of ISO 10218-1 hand guiding
    power_limit: null          # W: off (each limit adds barrier rows to the small QP)
    energy_limit: null         # J: off
    payload: 0.0               # kg, nothing carried beyond the hand (part of the arm)
    box_lower: [0.35, -0.20, 0.30]   # m, workspace box on x_r, about the home TCP ...
    box_upper: [0.75, 0.03, 0.70]    # m, ... whose +y side stops the operator's 4 cm pull at 3 cm
    use_arm_limits: true       # the FR3's joint ranges
    alpha_velocity: 20.0       # 1/s, velocity barriers: dh/dt >= -alpha_velocity h
    alpha1: 5.0                # 1/s, box barrier h2 = hdot + alpha1 h
    alpha2: 20.0               # 1/s, and dh2/dt >= -alpha2 h2

interaction:
  disturbance: null    # the friction is the disturbance here
  human_force: null    # no scripted force: the operator's force comes out of the coupled state
  operator:            # docs/model.md section 11; typical values, not a standard
    type: impedance
    mass: 1.5                  # kg, effective hand/arm mass (1-3 kg typical)
    damping: 25.0              # N s/m, arm endpoint damping (10-60 typical)
    stiffness: 300.0           # N/m, relaxed arm endpoint stiffness (100-1000 relaxed)
    grasp_stiffness: 2.0e4     # N/m, grip; |lambda| dt = 0.12 at dt = 1e-3 (limit 0.3)
    grasp_damping: 150.0       # N s/m, grip
    intent: null               # the intended path is reference.path (x_d) ...
    intent_offset:             # ... plus this offset, m
      type: half_sine_pulse
      amplitude: [0.0, 0.04, 0.0]   # m, 4 cm along +y at the peak
      t_start: 2.0             # s
      t_end: 6.0               # s

controllers:
  - type: ARINNSE
    name: ARINNSE
    ks: 50.0                 # N m s/rad, as panda_hri (the paper's 20 is small for a 7-joint arm's load)
    kw: 1.0                  # paper
    kn: 1.0                  # paper
    xi: 50.0                 # 1/s
    eta: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]   # 1/s
    epsilon: 1.0e-3          # rad/s
    rbf:                     # RBFNetwork.grid default for 7 joints: 9 nodes on the diagonal of the 42-D input
      n_nodes: 9
      low: -2.0
      high: 2.0
      sigma: 3.0
      u_scale: 20.0          # N m

implementation:
  mode: digital              # the FCI's loop, not the paper's continuous ODE
  seed: 0                    # jax.random.key(0) draws the force noise
  period: 1.0e-3             # s, 1 kHz, libfranka
  discretization: euler      # controller states advance once per period, as firmware does
  sensing_delay: 0           # periods: the FCI hands the controller the state of the same tick
  actuation_delay: 1         # periods: the command of tick k applies in tick k+1 (one FCI round trip)
  encoder: null              # the FCI reports q already resolved (no quantization modelled)
  velocity: null             # the FCI reports dq: the controller uses it as measured
  force_sensor:              # O_F_ext_hat_K, the FCI's external-force estimate from joint torques
    noise_std: 0.3           # N per axis (choice: the estimate's noise is of this order)
    bias: 0.0                # N, zeroed at start
  force_filter:
    kind: exponential        # y_k = c x_k + (1 - c) y_(k-1), ros2_control admittance_controller
    coefficient: 0.05        # its filter_coefficient default
    cutoff: 10.0             # Hz, unused by the exponential filter
  jitter: null               # a PREEMPT_RT host keeps the FCI's period
  packet_loss: null          # none (libfranka stops the arm on lost packets anyway)
  actuator:                  # libfranka's order: low-pass, torque limits, torque-rate limit
    torque_limit: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]   # N m, libfranka (the FR3's tau_J_max)
    rate_limit: 1000.0       # N m/s, libfranka's kMaxTorqueRate
    cutoff: 100.0            # Hz, libfranka's lowpassFilter default cutoff
  anti_windup:
    method: clamping         # conditional integration
    gain: 100.0              # 1/s, unused by clamping
    freeze_adaptation: true  # ARINNSE's weights and robust-gain integral stop while a joint is limited
