# The field-quality ladder's base grid: the replicates grid (experiments/replicates.yaml: the reduced
# grid N_poses {10, 25, 45} x N_pixels {100, 500} x N_pts {16, 32}, which holds Table 2's setting of
# 45 poses, 100 px, 16 pts; every sampler and mode) on lego and fern with 10 replicates. Its datasets
# and field are the replicates grid's, so its trial ids at 10 CPU-minutes are that grid's, and
# experiments/field_ladder.yaml's variants train fields of other budgets.
name: field_ladder
description: The reduced grid with 10 independent replicates per scene, lego and fern
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: &forward_facing_train {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100, 500]
n_pts: [16, 32]
n_poses: [10, 25, 45]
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
  trials_per_call: 2
results:
  dir: results/field_ladder/baseline
  models: models
