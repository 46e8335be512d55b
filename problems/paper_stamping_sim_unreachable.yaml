# The stamp placed 1.05 m from the base (on the table, near its far edge), out of the Panda's reach: expected status INFEASIBLE, naming the
# Grasp of the stamp.
demo:
  generate: {task: paper_stamping, scenario: sim, seed: 0, index: 0, duration: 60.0}
new_poses:
  stamp: [1.05, 0.0, 0.0]
backend: {name: casadi, options: {max_cpu_time: 3}}
