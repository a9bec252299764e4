# phrikit/TakeoverHRI-v0 (docs/envs.md): the shipped takeover run (hri_takeover.yaml, docs/model.md
# section 13) with a policy that requests a cooperation mode every 10 ms (10 RK4 steps of the loop).
# The human keeps priority: the request can only make the mode more human-led than the takeover
# latch's own (mode = min(latch, request)), so a push >= F_manual is manual whatever is requested.
# Units: SI (s, m, N).
id: phrikit/TakeoverHRI-v0
experiment: hri_takeover          # the paper's HRI run, four scripted pushes along -x, modes and a stop, 30 s
controller: ARINNSE
control_period: 0.01              # s: 100 Hz, 10 steps of simulation.dt = 1 ms
action:
  type: mode                      # Discrete(4): 0 manual, 1 assistive, 2 autonomous, 3 no request
observation: [x_error, xdot, F_h, mode, blend, estop, phase]   # m, m/s, N, code, 1, 0/1, 1: 10 numbers
reward:                           # -0.01 s * 1e4 |x - x_d|^2: tracking x_d in cm
  x_error: 1.0e4
randomize:                        # the pushes' peaks x0.5-2 per episode: which thresholds they cross varies
  interaction.human_force.amplitudes: [0.5, 2.0]
failure_penalty: 10.0
