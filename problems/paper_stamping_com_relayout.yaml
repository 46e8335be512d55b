# Paper stamping (novel task: ink the stamp on the pad, press it on the paper), cluttered ComScenario:
# a full re-layout - the stamp, the ink pad, the paper and all four distractors placed anew (the
# project's layout sampler, python -m tbbf_planner.evaluation.suite's new_layout_poses, seed 1; moved
# 3.5-82 cm from the demonstration's layout). The bundled default problem of `make demo`.
demo:
  generate: {task: paper_stamping, scenario: com, seed: 0, index: 0, duration: 60.0}
new_poses:
  stamp: [0.5727, 0.0202, -0.1597]
  ink_pad: [0.6268, 0.4106, 2.7111]
  paper: [0.3912, 0.3996, 0.0529]
  pen_holder: [0.4219, -0.4337, 3.0096]
  green_apple: [0.6239, -0.3884, 2.0915]
  tissue_box: [0.2567, -0.2111, 0.0705]
  blue_book: [0.3938, 0.0757, 1.756]
backend: {name: casadi}
