# The dry run's estimate against a real launch (benchmarks/check_estimate.py; BENCHMARKS.md,
# "The dry-run estimate"):
# 480 short real-data trials, lego and fern with the reproduction grid's fields.
name: estimate_check
description: A small real-data grid to check the dry run's time estimate against
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100, 500]
n_pts: [16]
n_poses: [10, 25]
seeds: [0, 1, 2, 3, 4]
iterations: 20
trial: {orb_detector: opencv}
field:
  type: grid
  train: {minutes: 10, test_views: 10}
resources: {num_cpus: 1, num_gpus: 0.25, trials_per_call: 2}
results: {models: models}
mlflow: {enabled: true}
