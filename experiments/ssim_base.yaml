# The Table 2 setting (100 px, 45 poses, 16 pts) on lego and fern, every sampler and mode, 10
# independent replicates: the base grid of experiments/ssim.yaml. Its trials are those of
# experiments/replicates.yaml at that setting (the same ids), so the baseline can be taken from there.
name: ssim
description: Table 2 setting on lego and fern, 10 replicates, for the SSIM patch likelihood
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100]
n_pts: [16]
n_poses: [45]
seeds: [0]
replicates: 10
iterations: 20
sigma_e: 2.0
trial: {orb_detector: opencv}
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
