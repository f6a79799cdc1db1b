# The main job: the paper's study on the built-in configuration, end to end. Verification of the
# error model (Fig. 5), sensitivity (Fig. 6), simulated calibration (Table 5, Fig. 10),
# compensation with held-out validation (Tables 6-7 form, Fig. 13) and the paper's own Table 6
# data with leave-one-pose-out validation, and optimal pose planning against random poses.
kind: study
title: Calibration study of the 3-PSU&S manipulator (Sun et al. 2016, reproduced and extended)
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  parts: [verify_error_model.yaml, sensitivity.yaml, simulate_calibration.yaml, compensation.yaml, paper_table6.yaml,
          pose_planning_main.yaml]
