# A small grid on the built-in procedural scene: no data, no GPU, no training (the scene's own field).
#   python -m orchestrator.launch experiments/quickstart.yaml
name: quickstart
description: All six samplers, both modes, on the procedural scene with its own field
datasets:   # with the procedural field only the test views' images are needed (all poses are kept)
  - {name: procedural, format: procedural, options: {splits: [test]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100]
n_pts: [16]
n_poses: [10, 20]
seeds: [0, 1]
iterations: 20
field:
  type: procedural
resources:
  num_cpus: 1
  trials_per_call: 4
results:
  dir: results/quickstart
