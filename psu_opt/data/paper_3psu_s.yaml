# The 3-PSU&S manipulator of Sun et al. (2016), Table 3, with a three-target tracker set-up.
geometry:            # nominal dimensions (paper Table 3), mm
  a_mm: 160.0
  b_mm: 216.0
  l_mm: 280.0
  h_mm: 567.0
  h0_mm: 75.0
workspace_deg:       # prescribed workspace (paper Table 3), [low, high]
  psi: [0.0, 360.0]
  theta: [0.0, 30.0]
  phi: [-60.0, -15.0]
tracker:
  targets_mm:        # SMR nests on the platform, O'-uvw; 120 mm from O', 20 mm above the platform plane
    T1: [120.0, 0.0, 20.0]
    T2: [-60.0, 103.923, 20.0]
    T3: [-60.0, -103.923, 20.0]
  registration:      # tracker frame in the base frame: p_base = rotation . p_tracker + translation_mm
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    translation_mm: [-2400.0, 770.0, -245.0]
  noise_std_mm: 0.015  # Leica AT901-class single-point noise
