# Linear screw-theory error model against the exact chain (paper Sec. 3.2, Fig. 5).
# Table 2's poses II and III are unreachable with Table 3's geometry (see the report), so II' and
# III' keep their psi and theta and take a torsion inside the prescribed workspace.
kind: verify_error_model
title: Verification of the geometric error model (Fig. 3-5)
config: ../configs/paper_3psu_s.yaml
seed: 0
options:
  poses_deg: [[35.0, 15.0, 60.0], [45.0, 20.0, -30.0], [55.0, 20.0, -45.0]]
  pose_names: ["I", "II'", "III'"]
  limb: 1
