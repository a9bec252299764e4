# Section 4.1 of Chen et al. (2025) on a 1 kHz digital loop: the file paper_tracking.yaml plus an
# implementation section. Run the study with `phrikit digital-study` (see the README, "On a real loop").
# Section 4.1 of Chen et al., "Human-Robot Interaction for a Manipulator Based on a
# Neural Adaptive RISE Controller Using Admittance Model", Electronics 2025, 14(24), 4862.
# Tracking without interaction: SMC, RISE and ARINNSE on q_d(t) = [sin t, cos t].
# Every value is spelled out. "paper" marks a value the paper states; "model.md sec. 8" marks a
# default for what the paper leaves open (docs/model.md section 8).
# Units: SI throughout (rad, rad/s, N m, kg m^2, s).

name: digital_loop
title: "Section 4.1 on a 1 kHz digital loop: joint tracking by SMC, RISE and ARINNSE with sensors and actuators"
description: >
  Ideal conditions without external interaction: no admittance (q_r = q_d),
  no disturbance, no human force. Metrics E2a[e], Ema and E2a[U] per joint
  over [0, Tf] (Tables 1 and 2 of the paper); Figures 5-10.

robot:
  type: two_link
  b1: 3.473            # kg m^2, paper
  b2: 0.196            # kg m^2, paper
  b3: 0.242            # kg m^2, paper
  g: 9.8               # m/s^2, paper
  l1: 0.26             # m, model.md sec. 8 (paper gives no link lengths; unused without a Cartesian loop)
  l2: 0.286            # m, model.md sec. 8
  singularity_margin: 0.01   # smallest |sin q2| of an inverse-kinematics solution (unused here)

simulation:
  t_final: 20.0        # s, model.md sec. 8 (the paper's run length is not stated; its plots span 20 s)
  dt: 1.0e-3           # s, fixed-step RK4 over plant and controller states together, model.md sec. 8
  metrics_window: 2.0  # s, Ema is the max |e| over the last 2 s, paper

initial_state:
  q0: [0.0, 1.0]       # rad, paper
  qdot0: [0.0, 0.0]    # rad/s, model.md sec. 8 (not stated in the paper; note qdot_d(0) = [1, 0])

reference:
  type: joint          # no admittance: q_r = q_d
  trajectory:
    type: sinusoid     # offset + amplitude * sin(omega t + phase)
    amplitude: [1.0, 1.0]                # rad
    omega: [1.0, 1.0]                    # rad/s
    phase: [0.0, 1.5707963267948966]     # rad: [sin t, cos t] = [sin t, sin(t + pi/2)]
    offset: [0.0, 0.0]                   # rad

interaction:
  disturbance: null    # f_d = 0, "ideal conditions without external interaction", model.md sec. 8
  human_force: null    # no human force in Section 4.1

controllers:
  - type: SMC          # model-based law reconstructed in model.md sec. 5 (the paper does not give it):
                       # s = edot + lam e, U = M(q)(qddot_r - lam edot) + C qdot + G - beta sign(s);
                       # the model is the exact arm above
    name: SMC
    lam: [5.0, 5.0]          # 1/s, lambda_smc = diag(5, 5), paper
    beta: 1.5                # N m, beta_smc, paper
    boundary_layer: 0.0      # rad/s, 0 = pure sign (the paper states no boundary layer)

  - type: RISE         # Xian et al. 2004, integrated form, U(0) = 0
    name: RISE
    ks: 20.0                 # ks1, paper
    beta: 5.8                # beta_c1, paper
    xi: 20.0                 # 1/s, xi1, paper
    eta: [1.5, 1.5]          # 1/s, eta1 = diag(1.5, 1.5), paper

  - type: ARINNSE      # the paper's controller, Section 3
    name: ARINNSE
    ks: 20.0                 # paper
    kw: 1.0                  # paper
    kn: 1.0                  # paper
    xi: 20.0                 # 1/s, paper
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
