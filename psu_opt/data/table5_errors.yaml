description: >-
  The 26 given errors of the paper's Table 5 (mm, deg), by catalog name. lc_T1_* is the offset of
  the measured point P, taken as target T1.
errors:
  dd_1: 0.8
  dx01_1: 0.4
  dy01_1: 0.3
  da01_1: 0.05
  db01_1: 0.01
  dl_1: 1.0
  dz76_1: 0.2
  dd_2: 0.7
  dx01_2: 0.5
  dy01_2: 0.2
  da01_2: 0.1
  db01_2: 0.01
  dl_2: 1.0
  dz76_2: 0.3
  dd_3: 0.5
  dx01_3: 0.1
  dy01_3: 0.2
  da01_3: 0.06
  db01_3: 0.02
  dl_3: 1.0
  dz76_3: 0.4
  dh: 0.8
  dh0: 0.8
  lc_T1_x: 0.5
  lc_T1_y: 0.6
  lc_T1_z: 0.8
