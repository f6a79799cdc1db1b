psu_opt_model: 1
config:
  geometry:
    a_mm: 160.0
    b_mm: 216.0
    l_mm: 280.0
    h_mm: 567.0
    h0_mm: 75.0
  workspace_deg:
    psi:
    - 0.0
    - 360.0
    theta:
    - 0.0
    - 30.0
    phi:
    - -60.0
    - -15.0
  tracker:
    targets_mm:
      T1:
      - 120.0
      - 0.0
      - 20.0
      T2:
      - -60.0
      - 103.923
      - 20.0
      T3:
      - -60.0
      - -103.923
      - 20.0
    registration:
      rotation:
      - - 1.0
        - 0.0
        - 0.0
      - - 0.0
        - 1.0
        - 0.0
      - - 0.0
        - 0.0
        - 1.0
      translation_mm:
      - -2400.0
      - 770.0
      - -245.0
    noise_std_mm: 0.015
  identification:
    parameters:
    - dd_1
    - dd_2
    - dd_3
    - dl_1
    - dl_2
    - dl_3
    - dh
    - lc_T1_z
    method: iterated
method: iterated
data:
  source: data.csv
  kind: points
  poses: 12
  readings: 36
parameters:
- dd_1
- dd_2
- dd_3
- dl_1
- dl_2
- dl_3
- dh
- lc_T1_z
identified:
  dd_1:
    value: 0.8297375566892042
    std: 0.04352936063631168
    unit: mm
  dd_2:
    value: -0.51700276781862
    std: 0.03586390928206079
    unit: mm
  dd_3:
    value: 0.04928195644717074
    std: 0.03325314436557655
    unit: mm
  dl_1:
    value: 0.5375827419574061
    std: 0.03662192988885657
    unit: mm
  dl_2:
    value: 0.011287739117378771
    std: 0.03029923005417185
    unit: mm
  dl_3:
    value: -0.44006439923981744
    std: 0.027557842695989723
    unit: mm
  dh:
    value: 0.299258481647479
    std: 0.003536821773213357
    unit: mm
  lc_T1_z:
    value: 0.20181964948940725
    std: 0.00723165798718488
    unit: mm
fixed: {}
poorly_determined_sigma_in_tolerances: {}
identifiability:
  rank: 8
  n_parameters: 8
  rank_rtol: 1.0e-08
  condition_number: 63.45486455719083
  singular_values:
  - 129.34233780963595
  - 69.6397471645586
  - 64.8538879347684
  - 34.98621112894244
  - 12.686419771506412
  - 3.225965016366528
  - 2.462813017612719
  - 2.038336047397309
  base:
  - dd_1
  - dd_2
  - dd_3
  - dl_1
  - dl_2
  - dl_3
  - dh
  - lc_T1_z
  dependent: []
  combinations: {}
  statements: []
residuals:
  unit: mm
  rms: 0.02655397564835433
  max: 0.05121627203492722
  chi2: 112.81817963734316
  dof: 100.0
  chi2_per_dof: 1.1281817963734317
  sigma: 0.015
  per_pose:
  - pose: '0'
    rms: 0.0354758423443877
  - pose: '1'
    rms: 0.031335086534971954
  - pose: '2'
    rms: 0.021870761156121205
  - pose: '3'
    rms: 0.019252768757198765
  - pose: '4'
    rms: 0.03602056199822362
  - pose: '5'
    rms: 0.018483674404922004
  - pose: '6'
    rms: 0.024891670475197424
  - pose: '7'
    rms: 0.03169071243973486
  - pose: '8'
    rms: 0.030112499722351433
  - pose: '9'
    rms: 0.023095396053198762
  - pose: '10'
    rms: 0.02062158353223523
  - pose: '11'
    rms: 0.015604738072711568
  flagged: []
solver:
  alpha: 0.0374130850656265
  alpha_rule: gcv
  effective_parameters: 7.9810812078946185
  status: converged
  success: true
  iterations: 4
  seconds: 0.3260278029999881
