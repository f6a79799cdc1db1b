# Nominal workspace study of the paper's manipulator: reachability, round trip, cond(Jx) map.
kind: workspace
title: Nominal workspace study, 3-PSU&S (Table 3)
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  grid: {psi: 36, theta: 16, phi: 4}
  random_poses: 5000
  margin_deg: 10.0
