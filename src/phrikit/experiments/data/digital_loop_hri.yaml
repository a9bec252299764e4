# Section 4.2 of Chen et al. (2025) on a 1 kHz digital loop: the file paper_hri.yaml plus the
# implementation section of digital_loop.yaml. Run the study with `phrikit digital-study`.
# Section 4.2 of Chen et al., "Human-Robot Interaction for a Manipulator Based on a
# Neural Adaptive RISE Controller Using Admittance Model", Electronics 2025, 14(24), 4862.
# Human-robot interaction: Cartesian admittance outer loop + ARINNSE inner loop on the
# minimum-jerk path, with the joint disturbance d(t) = 10 sin t [1, 1] and a human push
# from 10 s to 15 s.
# Every value is spelled out. "paper" marks a value the paper states; "model.md sec. 8" marks a
# default for what the paper leaves open (docs/model.md section 8).
# Units: SI throughout (rad, m, N, N m, kg, s).

name: digital_loop_hri
title: "Section 4.2 on a 1 kHz digital loop: the human push through a filtered F/T sensor"
description: >
  The admittance model reshapes the desired path x_d(t) into the reference x_r(t) from
  the human force; inverse kinematics gives q_r; ARINNSE tracks q_r under the joint
  disturbance. Metrics per joint over [0, Tf] (Table 3 of the paper); Figures 11-18.

robot:
  type: two_link
  b1: 3.473            # kg m^2, paper
  b2: 0.196            # kg m^2, paper
  b3: 0.242            # kg m^2, paper
  g: 9.8               # m/s^2, paper
  l1: 0.26             # m, model.md sec. 8: the only pair with Psi([0.5, 0.9]) = x_d(0) to 2e-5 m
  l2: 0.286            # m, model.md sec. 8
  singularity_margin: 0.01   # smallest |sin q2| of an inverse-kinematics solution

simulation:
  t_final: 30.0        # s, the minimum-jerk move lasts T = 30 s, paper
  dt: 1.0e-3           # s, fixed-step RK4 over plant, admittance and controller states, model.md sec. 8
  metrics_window: 2.0  # s, Ema is the max |e| over the last 2 s, paper

initial_state:
  q0: [0.5, 0.9]       # rad, paper
  qdot0: [0.0, 0.0]    # rad/s, model.md sec. 8 (not stated; the path starts at rest)

reference:
  type: cartesian_admittance   # Md (xddot_r - xddot_d) + Cd (xdot_r - xdot_d) + Gd (x_r - x_d) = F_h - F_d
  Md: [10.0, 10.0]     # kg, diag(10, 10), paper
  Cd: [10.0, 10.0]     # N s/m, diag(10, 10), paper
  Gd: [1.0, 1.0]       # N/m, diag(1, 1), paper
  F_d: [0.0, 0.0]      # N, desired contact force: free guidance, model.md sec. 8
  path:                # x_d(t), m: the paper's minimum-jerk polynomials, ascending powers of t (s)
    type: polynomial
    coefficients:
      #   t^0      t^1  t^2  t^3          t^4          t^5
      - [0.2768,   0.0, 0.0, -1.4795e-5,  7.3975e-7,  -9.8634e-9]   # x_d1, paper
      - [0.4065,   0.0, 0.0,  2.1242e-5, -1.0621e-6,   1.4162e-8]   # x_d2, paper

interaction:
  disturbance:         # f_d(t) = d(t) = [10 sin t, 10 sin t] N m on the joints, whole run, paper
    type: sinusoid
    amplitude: [10.0, 10.0]    # N m
    omega: [1.0, 1.0]          # rad/s
    phase: [0.0, 0.0]          # rad
    offset: [0.0, 0.0]         # N m
  human_force:         # F_h on the end-effector, 10 s to 15 s (paper); shape and size model.md sec. 8
    type: half_sine_pulse      # amplitude sin(pi (t - t_start) / (t_end - t_start)) on [t_start, t_end)
    amplitude: [0.05, 0.0]     # N, along +x (Gd = 1 N/m is so soft that 0.05 N moves x_r about 1 cm)
    t_start: 10.0              # s, paper
    t_end: 15.0                # s, paper

controllers:
  - type: ARINNSE      # the paper's controller, Section 3, Section 4.2 gains
    name: ARINNSE
    ks: 100.0                # paper
    kw: 1.0                  # paper
    kn: 1.0                  # paper
    xi: 100.0                # 1/s, paper
    eta: [1.5, 1.5]          # 1/s, paper
    epsilon: 1.0e-3          # rad/s, dead zone of beta (30), model.md sec. 8 (not stated in the paper)
    rbf:                     # model.md sec. 8: the paper gives no RBF design; phrikit's RBFNetwork.grid default
      n_nodes: 9             # Gaussian nodes, centres on the diagonal of the scaled input cube
      low: -2.0              # first centre level (scaled input units)
      high: 2.0              # last centre level
      sigma: 3.0             # common width (scaled input units)
      u_scale: 20.0          # N m, divisor of the U entries of alpha = [q, qdot, q_r, qdot_r, qddot_r, U]

# The controller as it runs on a real arm: a 1 kHz digital loop (phrikit.digital.DigitalLoop).
# Names, units, bounds and defaults of each key are those of the phrikit.digital classes; every
# value is written out anyway, with where it comes from. Leave a component out for none.
implementation:
  mode: digital              # continuous: the ODE of the paper (as without this section)
  seed: 0                    # jax.random.key(0) draws the jitter, packet loss and force noise
  period: 1.0e-3             # s, 1 kHz: the Franka Control Interface (FCI) real-time rate
  discretization: euler      # controller states advance once per period, as firmware does
  sensing_delay: 0           # periods: the FCI hands the controller the state of the same tick
  actuation_delay: 1         # periods: the command computed in tick k is applied in tick k+1 (one
                             # FCI round trip; choice, the paper has no loop)
  encoder:
    counts_per_rev: 614400   # the encoders of Xian and Dixon's RISE test rigs (Xian et al. 2004)
  velocity:                  # backward difference of the encoder samples, then a low-pass
    filter: lowpass          # first-order Tustin low-pass (choice: the paper measures qdot exactly)
    cutoff: 100.0            # Hz, a tenth of the sampling rate (choice)
  force_sensor:              # ATI-class 6-axis F/T sensor on the wrist
    noise_std: 0.03          # N per axis, about half the 1/16 N Fx/Fy resolution ATI states for the
                             # Mini45 (SI-145-5 calibration); the 4.2 push is only 0.05 N
    bias: 0.0                # N, the sensor is tared before the run
  force_filter:
    kind: exponential        # y_k = c x_k + (1 - c) y_(k-1), ros2_control admittance_controller
    coefficient: 0.05        # its filter_coefficient default
    cutoff: 10.0             # Hz, unused by the exponential filter
  jitter:
    amplitude: 0.02          # each period lasts 1 ms (1 +- 0.02): +-20 us, the order of a PREEMPT_RT
                             # kernel's scheduling latency (assumption; the FCI tolerates < 1 ms)
  packet_loss:
    probability: 1.0e-3      # one command in a thousand lost (assumption)
    max_consecutive: 20      # the FCI stops the arm after 20 consecutive lost packets (libfranka)
  actuator:                  # libfranka's order: low-pass, torque limits, torque-rate limit
    torque_limit: [60.0, 16.0]   # N m. The paper's arm states no limits: 1.5 x the largest |U| of the
                                 # continuous 4.1 and 4.2 runs after their first second (40.3 and
                                 # 10.5 N m), so the start-up peak of RISE and ARINNSE (78.5 N m on
                                 # joint 1) is cut and the steady motion is not
    rate_limit: 1000.0       # N m/s, the FCI's joint torque-rate limit
    cutoff: 100.0            # Hz, libfranka's lowpassFilter default cutoff
  anti_windup:               # only for controllers with an integral (RISE, ARINNSE); SMC runs without
    method: clamping         # conditional integration
    gain: 100.0              # 1/s, unused by clamping
    freeze_adaptation: true  # ARINNSE's weights and robust-gain integral stop while a joint is limited
