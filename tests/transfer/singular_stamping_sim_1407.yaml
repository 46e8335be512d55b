format: tbbf.transfer_problem
demo:
  generate:
    task: paper_stamping
    scenario: sim
    seed: 1105040589
    index: 0
    duration: 60.0
new_poses:
  stamp:
  - 0.2573
  - -0.1697
  - 2.6582
  ink_pad:
  - 0.2865
  - 0.3081
  - 2.9468
  paper:
  - 0.6039
  - 0.0716
  - -0.2036
backend:
  name: casadi
  options: {}
