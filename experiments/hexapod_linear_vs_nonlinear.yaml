# Linear against nonlinear identification on the hexapod (hexapod_study.yaml, part 3): a small
# sweep on the sweep engine over error size and tracker noise at two pose counts, each trial's
# hexapod drawn with every error of the classic model uniform in ±size × its tolerance, identified
# by all four methods on the same data; held-out position of O' and orientation after
# compensation. Runs in about a minute on two processes (psu-opt run --workers 2).
kind: linear_vs_nonlinear
title: Linear versus nonlinear identification of the hexapod over error size and noise
config: ../configs/hexapod.yaml
seed: 0
options:
  errors_drawn: standard
  parameters: standard
  error_scale: [1.0, 5.0, 20.0]
  home_offset_mm: [0.0, 3.0]
  noise_mm: [0.005, 0.05]
  poses: [30, 60]
  repetitions: 3
  methods: [linear, iterated, nonlinear, map]
  validation_poses: 100
  linear_factor: 1.5
  headline_poses: 60
