# Simulated calibration (paper Sec. 5, Table 5, Fig. 10): the 26 given errors, 54 poses spread
# over the workspace, tracker noise 0.002 mm; every method, without and with noise; the paper's
# single measured point P (target T1) and all three targets.
kind: simulate_calibration
title: Simulated calibration with the Table 5 errors (Table 5, Fig. 10)
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  errors: table5_errors.yaml
  parameters: paper-26
  poses: 54
  noise_mm: 0.002
  target_sets: [[T1], [T1, T2, T3]]
  methods: [linear, iterated, nonlinear]
  repetitions: 20
  validation_poses: 200
