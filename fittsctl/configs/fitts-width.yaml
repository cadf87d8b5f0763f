# The classic width experiment, where the end-point accuracy bound binds: 3 distances straight ahead
# (A = 10, 15, 25 cm from the start) x 8 radii from 1.2 to 4 cm = 24 tasks, planned offline and executed
# by online MPC ten times each (enough repeats for an effective width). Open loop, the smallest radii are
# infeasible at the longer distances (the plan cannot bound the end-point std below about r = 0.012 m
# there): those trials are recorded failures, which `fit` lists as skipped with IPOPT's status.
name: fitts-width
model: model.yaml
modes: [plan, mpc]
base:
  start: {hand: [0.0, 0.30]}        # m
  velocity_accuracy: 0.2            # m/s
  motor_noise_std: 0.036
  initial_covariance: [2.0e-4, 1.0e-4, 1.0e-7, 1.0e-7]
  nodes: 40
  k_u: 1.0
  k_t: 100.0
mpc:
  replan_interval: 0.1              # s
  max_replans: 50
  repeats: 10
  seed: 0                           # each trial's seed is derived from this and its index
  integrator: trapezoid
  replan_covariance: initial
grid:
  target: [[0.0, 0.40], [0.0, 0.45], [0.0, 0.55]]
  radius: [0.012, 0.015, 0.018, 0.022, 0.026, 0.030, 0.035, 0.040]
