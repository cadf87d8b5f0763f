kind: casadi
description: 'Imported from arm2d.bioMod by fittsctl model import-biomod (hand: marker
  hand; controls: activations).'
functions:
  dynamics: dynamics.casadi
  hand_position: hand_position.casadi
  segment_points: segment_points.casadi
joints:
  names:
  - upper_arm
  - forearm
  lower_rad:
  - 0.0
  - 0.0
  upper_rad:
  - 3.1416
  - 3.1416
muscles:
  names:
  - brachialis
  - lateral_triceps
  - anterior_deltoid
  - posterior_deltoid
  - biceps_short
  - triceps_long
control: activation
parameters: {}
casadi_version: 3.8.1
source:
  file: arm2d.bioMod
  sha256: a179a3ec5b31ef927d334745c279ed5878875d389671509115da380fba340d2b
  tool: biorbd-casadi 1.12.4
function_sha256:
  dynamics: b37c01a998a9496eaa20d8e40d2548e3ee462717cf6bcab420b42836669d8048
  hand_position: 48f8aca520c55593d59e33931aeb63f6b06ac4f4c56ac813d2672a6fbefcfd40
  segment_points: 08c2bb94c3eaeee3671d4f9f6c07d6c03735a6a851288d06f0cd88bf2e34f1eb
