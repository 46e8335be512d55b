# foam block flipping: one-shot com demonstration (seed 0) transferred to a
# new layout sampled with seed 0. Regenerate: python -m tbbf_planner.evaluation.suite make
demo:
  generate: {task: foam_block_flipping, scenario: com, seed: 0, index: 0, duration: 60.0}
new_poses:
  foam_block_a: [0.6667, -0.1215, -2.5514]
  foam_block_b: [0.496, -0.4136, 2.5616]
  flip_pad: [0.5037, 0.316, -0.1486]
  toy_blocks: [0.2981, 0.14, -2.728]
  notebook: [0.327, -0.2132, 2.0594]
  jam_jar: [0.6865, 0.0363, 0.6]
backend: {name: casadi}
