# Open-loop and feedback plans side by side: the paper's grid (16 targets x 8 radii) plus small radii down to
# 0.005 m, where the open-loop plan is infeasible (the example reach fails below about 0.012 m) and the feedback
# plan is not. Each trial is one plan; the fit reports modes plan and plan-feedback.
# Run: fittsctl sweep configs/fitts-feedback.yaml --workers 2; fittsctl fit runs/fitts-feedback
name: fitts-feedback
model: model.yaml
modes: [plan]                     # MPC replans open loop: this sweep compares plans only
base:
  start: {hand: [0.0, 0.30]}        # m
  velocity_accuracy: 0.2            # m/s
  motor_noise_std: 0.036
  initial_covariance: [2.0e-4, 1.0e-4, 1.0e-7, 1.0e-7]
  nodes: 40
  k_u: 1.0
  k_t: 100.0
  sensing: {position_std: 3.0e-4, velocity_std: 2.4e-3, delay_s: 0.0}
  feedback: {excitation_margin: 2.0, gains: free}
grid:
  formulation: [open-loop, feedback]
  target: [[0.0, 0.35], [0.0, 0.36], [0.0, 0.38], [0.0, 0.40], [0.0, 0.45], [0.0, 0.50], [0.0, 0.55], [0.0, 0.60],
           [0.1, 0.35], [0.1, 0.36], [0.1, 0.38], [0.1, 0.40], [0.1, 0.45], [0.1, 0.50], [0.1, 0.55], [0.1, 0.60]]
  radius: [0.005, 0.0075, 0.010, 0.015, 0.020, 0.030, 0.031, 0.032, 0.033, 0.035, 0.038, 0.039, 0.040]
