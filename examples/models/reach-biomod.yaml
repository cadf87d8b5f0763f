# The example reach (configs/reach.yaml) with examples/models/arm2d.bioMod, imported by
#   fittsctl model import-biomod examples/models/arm2d.bioMod --hand-marker hand --out examples/models/arm2d
# (the folder is in the repository, so this runs without biorbd). docs/MODELS.md.
name: reach-biomod
model: arm2d/model.yaml           # path relative to this file
start: {hand: [0.0, 0.30]}        # m; posture by inverse kinematics inside the joint ranges
target: [0.0, 0.45]               # m
radius: 0.03                      # m: per-axis 95 % bound of the end-point position (std <= radius / 2)
velocity_accuracy: 0.2            # m/s
motor_noise_std: 0.036
nodes: 40
k_u: 1.0
k_t: 100.0
initial_guess: {state: interpolate, duration_s: 0.3, activation: 0.01}
solver:
  max_iter: 3000
  tol: 1.0e-3
  dual_inf_tol: 3.0e-4
  constr_viol_tol: 1.0e-7
  print_level: 0
  linear_solver: mumps
mpc:
  replan_interval: 0.1
  max_replans: 50
  repeats: 3
  seed: 0
  integrator: trapezoid
  replan_covariance: initial
