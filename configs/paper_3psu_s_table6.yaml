# The paper's manipulator (Table 3) as set up for its Sec. 6 experiment: the 12 test poses of
# Table 6 have phi = 20 and 40 deg, outside the prescribed workspace (PAPER_NOTES sec. 8), so the
# workspace here spans them; it fixes which assembly branch forward solves start from.
geometry:
  a_mm: 160.0
  b_mm: 216.0
  l_mm: 280.0
  h_mm: 567.0
  h0_mm: 75.0
workspace_deg:
  psi: [0.0, 360.0]
  theta: [0.0, 30.0]
  phi: [10.0, 50.0]
tracker:
  targets_mm:
    T1: [120.0, 0.0, 20.0]
    T2: [-60.0, 103.923, 20.0]
    T3: [-60.0, -103.923, 20.0]
  registration:
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    translation_mm: [-2400.0, 770.0, -245.0]
  noise_std_mm: 0.015
identification:
  # Orientation-only data from 12 poses at two tilts: a small set. The measured frame (the
  # paper's u axis from datum holes, platform plane from three points) against the kinematic
  # platform frame, plus each slider's home offset and each leg's length. See
  # experiments/paper_table6.yaml for why.
  parameters: [frame_a, frame_b, frame_g, dd_1, dd_2, dd_3, dl_1, dl_2, dl_3]
  method: iterated
