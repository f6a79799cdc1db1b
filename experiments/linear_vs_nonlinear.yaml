# Linear against nonlinear identification at scale (beyond the paper): at which error sizes,
# noise levels and pose counts does the one-shot Tikhonov solve leave accuracy on the table, and
# how much do the bounded nonlinear solve and MAP with the tolerance prior buy? 144 trials, each
# identified by four methods on the same data; run it on several processes (psu-opt run
# --workers 2) or a Dask cluster (--scheduler ADDRESS). A run stopped part-way resumes.
kind: linear_vs_nonlinear
title: Linear versus nonlinear identification over error size, noise and pose count
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  errors_drawn: paper-26
  parameters: paper-26
  error_scale: [0.1, 1.0, 5.0, 20.0]
  home_offset_mm: [0.0, 3.0]
  noise_mm: [0.002, 0.015, 0.05]
  poses: [20, 54, 200]
  repetitions: 2
  methods: [linear, iterated, nonlinear, map]
  validation_poses: 100
  linear_factor: 1.5
  headline_poses: 54
