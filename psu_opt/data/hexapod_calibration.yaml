# The hexapod's simulated calibration (hexapod_study.yaml, part 1): the lab hexapod of
# configs/hexapod.yaml with every error of the classic model (joints, leg zeros, target offsets)
# drawn uniform in ±its tolerance, 60 poses over the workspace, tracker noise 0.015 mm; every
# method with the tolerance prior (MAP); held-out position of O' and orientation, before and after.
kind: simulate_calibration
title: Simulated calibration of the hexapod from tolerance-sized errors
config: hexapod.yaml
seed: 0
options:
  errors: tolerance
  parameters: standard
  poses: 60
  noise_mm: 0.015
  target_sets: [[T1, T2, T3]]
  methods: [linear, iterated, nonlinear]
  repetitions: 6
  validation_poses: 200
  registration_estimate: fixed
  prior: tolerance
