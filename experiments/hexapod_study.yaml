# The hexapod's study (issue 26): the Gough-Stewart hexapod of configs/hexapod.yaml calibrated
# from tolerance-sized errors by every method with held-out position and orientation accuracy,
# D- and K-optimal poses at two N against random ones, and linear against nonlinear
# identification on a small sweep (the sweep engine: run it with --workers 2). Each part is an
# experiment file of its own and can be run alone.
kind: study
title: Calibration study of the Gough-Stewart hexapod
config: ../configs/hexapod.yaml
seed: 0
options:
  parts: [hexapod_calibration.yaml, hexapod_planning.yaml, hexapod_linear_vs_nonlinear.yaml]
