# Calibration from the paper's own measurements (Sec. 6, Tables 6-7, Fig. 13).
#
# Data: experiments/paper_table6.csv, copied unchanged from Table 6 of Sun et al. (2016): 12 test poses, the commanded angles and the angles the tracker
# measured before and after the paper's calibration. Joint values follow from the nominal inverse
# (Eq. 3) at the commanded angles, since that is what the uncalibrated controller sent.
#
# Only 36 numbers (12 orientations) are available, so the parameter set is small: the measured
# frame's rotation (3), the slider home offsets (3) and the leg lengths (3). Larger sets are
# compared in the report, by leave-one-pose-out error.
kind: paper_data
title: Calibration from the paper's Table 6 measurements, with leave-one-pose-out validation
config: ../configs/paper_3psu_s_table6.yaml
seed: 0
options:
  data: paper_table6.csv
  compare:
    - [frame_a, frame_b, frame_g]
    - [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3]
    - [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3, dz76_1, dz76_2, dz76_3]
    - [dd_1, dd_2, dd_3, dl_1, dl_2, dl_3]
