format: tbbf.transfer_problem
demo:
  generate:
    task: spoon_tilting
    scenario: com
    seed: 720474540
    index: 0
    duration: 60.0
new_poses:
  spoon:
  - 0.5952
  - -0.241
  - 1.3809
  sugar_bowl:
  - 0.4191
  - 0.1689
  - -1.1484
  mug:
  - 0.3604
  - -0.1213
  - 2.154
  red_mug:
  - 0.3302
  - 0.4054
  - -2.692
  water_bottle:
  - 0.4525
  - 0.3308
  - -1.7281
  green_apple:
  - 0.3098
  - 0.0343
  - 2.4959
backend:
  name: casadi
  options: {}
