# A tiny tracking grid on the procedural scene (its own field: no data, no training): two samplers
# track two short paths each, in well under a minute. The end-to-end tests launch it.
#   python -m orchestrator.launch experiments/tracking_quick.yaml
name: tracking_quick
description: Tracking a rendered path on the procedural scene, tiny budget
datasets:
  - {name: procedural, format: procedural, options: {splits: [test], resolution: 40, n_test: 4}}
samplers: [rand, MSERrand]
modes: [pixel]
n_poses: [12]
n_pixels: [40]
n_pts: [12]
seeds: [0]
replicates: 2
iterations: 3
sequence:
  kind: path
  length: [3]
  first_iterations: 6
  motion_rotation_deg: [2.0]
  motion_translation: [0.05]
field:
  type: procedural
resources:
  num_cpus: 1
  trials_per_call: 1
results:
  dir: results/tracking_quick
