# Paper stamping (novel task), SimScenario, from an image: the new scene is an RGB-D image
# (paper_stamping_sim.npz: the layout of ../paper_stamping_sim_moved.yaml rendered under other light,
# colour stored as JPEG). tbbf solve registers the demonstration's objects in it first (registration.json,
# overlay.png) and plans on the perceived poses; the image carries the scene it was rendered from, so the
# simulation judges in that true scene.
demo:
  generate: {task: paper_stamping, scenario: sim, seed: 0, index: 0, duration: 60.0}
new_image: paper_stamping_sim.npz
backend: {name: casadi, options: {max_iter: 300}}
