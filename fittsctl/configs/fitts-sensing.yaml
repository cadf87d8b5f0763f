# The paper's Fitts experiment executed by MPC with sensing: 128 tasks x 3 noisy reaches in which an extended
# Kalman filter estimates the state from the hand sensed with noise and a delay. make reproduce runs it at delays
# 0, 0.05 and 0.1 s (--set base.sensing.delay_s=...) and once with mpc.estimator=true-state, the paper's MPC on the
# same motor noise. One delay per sweep folder: fit pools the trials of a folder's mode (mpc-ekf).
# Run: fittsctl sweep configs/fitts-sensing.yaml --workers 2; fittsctl fit runs/fitts-sensing --mpc-success true
name: fitts-sensing
model: model.yaml
modes: [mpc]
base:
  start: {hand: [0.0, 0.30]}        # m
  velocity_accuracy: 0.2            # m/s
  motor_noise_std: 0.036
  initial_covariance: [2.0e-4, 1.0e-4, 1.0e-7, 1.0e-7]
  nodes: 40
  k_u: 1.0
  k_t: 100.0
  sensing: {position_std: 3.0e-4, velocity_std: 2.4e-3, delay_s: 0.05}   # m, m/s, s
mpc:
  replan_interval: 0.1              # s
  max_replans: 50
  repeats: 3
  seed: 0                           # each trial's seed is derived from this and its index
  integrator: trapezoid
  replan_covariance: initial
  estimator: ekf
grid:
  target: [[0.0, 0.35], [0.0, 0.36], [0.0, 0.38], [0.0, 0.40], [0.0, 0.45], [0.0, 0.50], [0.0, 0.55], [0.0, 0.60],
           [0.1, 0.35], [0.1, 0.36], [0.1, 0.38], [0.1, 0.40], [0.1, 0.45], [0.1, 0.50], [0.1, 0.55], [0.1, 0.60]]
  radius: [0.030, 0.031, 0.032, 0.033, 0.035, 0.038, 0.039, 0.040]
