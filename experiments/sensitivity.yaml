# Monte-Carlo sensitivity of the pose to each error type under Table 4 (paper Sec. 4, Fig. 6),
# and the joint pre-calibration error analysis.
kind: sensitivity
title: Sensitivity analysis under the design tolerances (Table 4, Fig. 6)
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  workspace_sample: {mode: random, count: 1000}
  draws: 1000
  limbs: [1]
  threshold: 0.1
  joint: {poses: 4000, exact_subsample: 300}
