# Optimal pose planning (beyond the paper): D-, A-, E- and K-optimal measurement poses from convex
# experiment design, against random poses of the same number, judged by the identified
# parameters' uncertainty and by compensation accuracy at held-out poses.
kind: pose_planning
title: Optimal measurement poses against random ones
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  errors: table5_errors.yaml
  parameters: paper-26
  poses: 30
  candidates: 200
  criteria: [D, A, E, K]
  noise_mm: 0.015
  random_designs: 10
  validation_poses: 200
