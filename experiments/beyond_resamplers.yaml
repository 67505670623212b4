# Beyond the paper: the added resamplers (Loc-NeRF's Monte Carlo localisation, CEM with a
# smoothed update) beside the paper's, with MSERrand at the paper's Table 2 setting (100 px, 45 poses,
# 16 pts; 5 seeds), pixel mode. Datasets and field settings are experiments/sensitivity_base.yaml's,
# so the launch reuses its trained fields (models/). BENCHMARKS.md ("Beyond the paper") records the results.
#   python -m orchestrator.launch experiments/beyond_resamplers.yaml --data-root ../shared/datasets
name: beyond_resamplers
description: Monte Carlo localisation and smoothed CEM beside the paper's resamplers, MSERrand, Table 2 setting
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]},
     resamplers: [paper, mcl]}
samplers: [MSERrand]
resamplers: [paper, mcl, cem_smoothed]   # cem_smoothed is for object scenes: fern runs paper and mcl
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
