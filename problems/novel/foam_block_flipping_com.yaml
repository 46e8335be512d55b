# foam block flipping: one-shot com demonstration (seed 0) transferred to a
# new layout sampled with seed 0. Regenerate: python -m tbbf_planner.evaluation.suite make
demo:
  generate: {task: foam_block_flipping, scenario: com, seed: 0, index: 0, duration: 60.0}
new_poses:
  foam_block_a: [0.5653, -0.385, -1.1998]
  foam_block_b: [0.4124, -0.1324, -2.7001]
  flip_pad: [0.5358, 0.4006, 0.2442]
  blue_book: [0.5783, 0.0848, -2.0086]
  cereal_box: [0.6533, -0.1589, -2.9865]
  tissue_box: [0.2569, 0.2441, -2.4079]
  soda_can: [0.4173, -0.315, 2.2109]
backend: {name: casadi}
