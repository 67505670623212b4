# Independent replicates of the paper's study on the staged real scenes: the reduced grid
# (N_poses {10, 25, 45} x N_pixels {100, 500} x N_pts {16, 32}, which holds Table 2's setting of
# 45 poses, 100 px, 16 pts), every sampler and mode, 20 replicates per scene. Replicate r localises
# test view r mod n_views from its own start (initial particles and pixels), so the views are
# covered before any repeats and the replicates are independent; every sampler and mode of a
# replicate shares its start, so sampler comparisons are paired within it.
#   python -m orchestrator.launch experiments/replicates.yaml --data-root ../shared/datasets --skip-missing
# The datasets and field are the reproduction grid's, so its trained fields are reused.
name: replicates
description: The reduced grid with 20 independent replicates per scene
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: drums, format: blender}
  - {name: chair, format: blender}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: &forward_facing_train {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
  - {name: flower, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: *forward_facing_train}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100, 500]
n_pts: [16, 32]
n_poses: [10, 25, 45]
seeds: [0]
replicates: 20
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
  trials_per_call: 2
results:
  dir: results/replicates
  models: models
