# A lab 6-UPS Gough-Stewart hexapod (positioning stage class) with a three-target tracker set-up.
# Base joints in pairs 30 deg apart around 0, 120 and 240 deg on a 300 mm circle; platform joints
# in pairs 30 deg apart around 60, 180 and 300 deg on a 150 mm circle; legs 448-628 mm over the
# workspace box (its corners included).
mechanism: gough_stewart
geometry:
  base_joints_mm:      # B_1..B_6, U-joint centres, base frame
    - [289.778, -77.646, 0.0]
    - [289.778, 77.646, 0.0]
    - [-77.646, 289.778, 0.0]
    - [-212.132, 212.132, 0.0]
    - [-212.132, -212.132, 0.0]
    - [-77.646, -289.778, 0.0]
  platform_joints_mm:  # P_1..P_6, S-joint centres, platform frame (origin O' in the joints' plane)
    - [106.066, -106.066, 0.0]
    - [106.066, 106.066, 0.0]
    - [38.823, 144.889, 0.0]
    - [-144.889, 38.823, 0.0]
    - [-144.889, -38.823, 0.0]
    - [38.823, -144.889, 0.0]
workspace:             # O' in the base frame and R = Rz(rz) Ry(ry) Rx(rx), [low, high]
  px_mm: [-40.0, 40.0]
  py_mm: [-40.0, 40.0]
  pz_mm: [460.0, 540.0]
  rx_deg: [-8.0, 8.0]
  ry_deg: [-8.0, 8.0]
  rz_deg: [-12.0, 12.0]
tracker:
  targets_mm:          # SMR nests on the platform, platform frame; 120 mm from O', 30 mm above the joints
    T1: [120.0, 0.0, 30.0]
    T2: [-60.0, 103.923, 30.0]
    T3: [-60.0, -103.923, 30.0]
  registration:        # tracker frame in the base frame: p_base = rotation . p_tracker + translation_mm
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    translation_mm: [-2400.0, 770.0, 245.0]
  noise_std_mm: 0.015  # Leica AT901-class single-point noise
