# Beyond the paper: the added pixel samplers beside MSERrand at the paper's Table 2
# setting (100 px, 45 poses, 16 pts; 5 seeds), pixel mode, the paper's resamplers (CEM on lego,
# pick-and-perturb on fern). Datasets and field settings are experiments/sensitivity_base.yaml's,
# so the launch reuses its trained fields (models/). BENCHMARKS.md ("Beyond the paper") records the results.
#   python -m orchestrator.launch experiments/beyond_samplers.yaml --data-root ../shared/datasets
name: beyond_samplers
description: SIFT, GFTT, FAST, AKAZE and Canny samplers (fixed and rand) beside MSERrand, Table 2 setting
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
samplers: [SIFT, SIFTrand, GFTT, GFTTrand, FAST, FASTrand, AKAZE, AKAZErand, Canny, Cannyrand, MSERrand]
modes: [pixel]
n_pixels: [100]
n_pts: [16]
n_poses: [45]
seeds: [0, 1, 2, 3, 4]
iterations: 20
sigma_e: 2.0
field:
  type: grid
  train:
    minutes: 10
    test_views: 10
resources:
  num_cpus: 1
  num_gpus: 0.25
  train_num_gpus: 1
  trials_per_call: 4
results:
  models: models
mlflow:
  enabled: false
