# The paper's grid (Section 5): 5 scenes x 6 pixel samplers x 2 likelihood modes
# x N_pixels {100, 500, 1000} x N_pts {16, 32, 64} x N_poses {5, 10, ..., 50, 100} x 3 seeds
# = 17,820 trials, 20 iterations each, sigma_e = 2.
#   python -m orchestrator.launch experiments/full_grid.yaml --dry-run
#   python -m orchestrator.launch experiments/full_grid.yaml --address <head>:6379 --data-root /shared/datasets
name: full_grid
description: Rendering stable features, full grid of the paper
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}   # the staged lego is 200x200 already
  - {name: drums, format: blender}
  - {name: chair, format: blender}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: &forward_facing {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
  - {name: flower, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: *forward_facing}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100, 500, 1000]
n_pts: [16, 32, 64]
n_poses: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 100]
seeds: [0, 1, 2]
iterations: 20
sigma_e: 2.0
trial: {orb_detector: opencv}   # ORB as cv2.ORB_create(nfeatures=N) with OpenCV's defaults (REPRODUCTION.md)
field:
  type: grid
resources:
  num_cpus: 1
  num_gpus: 0.25      # four trial workers per GPU
  batch_trials: 4     # trials of one scene rendered in one forward pass on a GPU
  trials_per_call: 8
  max_retries: 2
results:
  dir: results/full_grid   # or a URI every node can reach, e.g. s3://bucket/nerfloc/full_grid
  models: models
