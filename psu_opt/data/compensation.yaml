# Compensation and held-out validation on a simulated manipulator (paper Sec. 6, Tables 6-7,
# Fig. 13): every error of the 18 types at five tolerances, calibrated from 54 poses with
# tracker noise 0.015 mm, then commanded at 200 poses it was not calibrated on.
kind: compensation
title: Compensation with a calibrated model, validated on held-out poses
config: paper_3psu_s.yaml
seed: 0
options:
  poses: 54
  noise_mm: 0.015
  error_set: paper-18-types
  error_scale: 5.0
  parameters: full
  method: nonlinear
  validation_poses: 200
  table_poses: 12
