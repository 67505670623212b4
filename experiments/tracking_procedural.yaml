# experiments/tracking.yaml's study on the procedural scene with its own field (no data, no
# training): smooth orbits rendered from the field, from test view r for replicate r.
#   python -m orchestrator.launch experiments/tracking_procedural.yaml
name: tracking_procedural
description: Tracking rendered orbits on the procedural scene, two per-frame budgets and the two between
datasets:   # a path needs only the test views' poses; their images are rendered once and cached
  - {name: procedural, format: procedural, options: {splits: [test]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_poses: [10, 45]
n_pixels: [100]
n_pts: [16]
iterations: [5, 20]
seeds: [0]
replicates: 3
trial: {orb_detector: opencv}
sequence:
  kind: path
  length: [8]
  first_iterations: 20
  motion_rotation_deg: [2.0]
  motion_translation: [0.05]
  path_rotation_deg: 2.0
field:
  type: procedural
resources:
  num_cpus: 1
  trials_per_call: 2
results:
  dir: results/tracking_procedural
