# Honest model selection on the paper's Table 6 data: which parameter set to identify from 12
# orientation-only poses is chosen by nested leave-one-pose-out (an inner leave-one-pose-out on
# 11 poses selects, the 12th scores), among the sets below, widened beyond paper_table6.yaml's
# with the U-joint points on the platform and the rail directions. The nested figure is the
# result; the best set's own leave-one-pose-out figure is optimistic by selection. Takes about a
# minute on one core (every set is fitted once per pair of poses left out).
kind: paper_data
title: Model selection on the paper's Table 6 data by nested leave-one-pose-out
config: ../configs/paper_3psu_s_table6.yaml
seed: 0
options:
  data: paper_table6.csv
  nested: true
  compare:
    - [frame_a, frame_b, frame_g]
    - [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3]
    - [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3, dz76_1, dz76_2, dz76_3]
    - [dd_1, dd_2, dd_3, dl_1, dl_2, dl_3]
    - [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3, dx76_1, dx76_2, dx76_3]
    - [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3, da01_1, da01_2, da01_3]
    - [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3, dz76_1, dz76_2, dz76_3, dx76_1, dx76_2, dx76_3]
