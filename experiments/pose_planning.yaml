# The planning study (beyond the paper): how few poses are enough, and which. For N from the
# smallest full-rank design to 54, D-, A-, E- and K-optimal poses (psu-opt plan), random poses
# (median and spread) and a regular grid, each judged by a simulated campaign on the exact chain:
# parameter σ, held-out orientation error after compensation, and cond(H). The main job runs a
# reduced version (pose_planning_main.yaml).
kind: pose_planning
title: "How few poses are enough: planned, random and grid designs against N"
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  errors: table5_errors.yaml
  parameters: paper-26
  poses: auto
  reference_poses: 54
  candidates: 200
  criteria: [D, A, E, K]
  grid: true
  noise_mm: 0.015
  random_designs: 10
  validation_poses: 200
