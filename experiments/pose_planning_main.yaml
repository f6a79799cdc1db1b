# The main job's planning part: pose_planning.yaml reduced to two sizes and the D and K criteria,
# so that the main job stays short. Run pose_planning.yaml for the whole sweep.
kind: pose_planning
title: Optimal measurement poses against random and grid ones (reduced sweep)
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  errors: table5_errors.yaml
  parameters: paper-26
  poses: [16, 30]
  reference_poses: 54
  candidates: 200
  criteria: [D, K]
  grid: true
  noise_mm: 0.015
  random_designs: 6
  validation_poses: 200
