# foam block flipping: one-shot sim demonstration (seed 0) transferred to a
# new layout sampled with seed 0. Regenerate: python -m tbbf_planner.evaluation.suite make
demo:
  generate: {task: foam_block_flipping, scenario: sim, seed: 0, index: 0, duration: 60.0}
new_poses:
  foam_block_a: [0.3197, -0.4314, -2.171]
  foam_block_b: [0.6357, -0.0331, -2.6244]
  flip_pad: [0.4078, -0.2081, -0.0927]
backend: {name: casadi}
