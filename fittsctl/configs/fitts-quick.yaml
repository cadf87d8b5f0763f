# A smoke test of the Fitts sweep: four offline plans (two distances, two target sizes).
name: fitts-quick
model: model.yaml
modes: [plan]
base:
  start: {hand: [0.0, 0.30]}
  velocity_accuracy: 0.2
  motor_noise_std: 0.036
  initial_covariance: [2.0e-4, 1.0e-4, 1.0e-7, 1.0e-7]
  nodes: 40
  k_u: 1.0
  k_t: 100.0
grid:
  target: [[0.0, 0.40], [0.0, 0.55]]
  radius: [0.03, 0.04]
