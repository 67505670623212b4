# A small grid on the built-in procedural scene: no data, no GPU, no training (exact field).
#   python -m orchestrator.launch experiments/quickstart.yaml
name: quickstart
description: All six samplers, both modes, on the procedural scene with its exact field
datasets:   # with the exact field only the test views' images are needed (all poses are kept)
  - {name: procedural, format: procedural, options: {splits: [test]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100]
n_pts: [16]
n_poses: [10, 20]
seeds: [0, 1]
iterations: 20
field:
  type: exact
resources:
  num_cpus: 1
  trials_per_call: 4
results:
  dir: results/quickstart
