# The hexapod's pose planning (hexapod_study.yaml, part 2): D- and K-optimal designs of two sizes
# (psu-opt plan over 6-D candidates) against random poses, each judged by one simulated campaign
# of the hexapod with tolerance-sized errors: parameter σ, held-out position of O' and orientation
# after compensation, cond(H). The reference is the median of random 60-pose campaigns.
kind: pose_planning
title: "Optimal measurement poses of the hexapod against random ones"
config: ../configs/hexapod.yaml
seed: 0
options:
  errors: tolerance
  parameters: standard
  poses: [15, 30]
  reference_poses: 60
  candidates: 300
  criteria: [D, K]
  grid: false
  noise_mm: 0.015
  random_designs: 6
  validation_poses: 100
