name: field_ladder-minutes_2.5
description: The reduced grid with 10 independent replicates per scene, lego and fern
data_root: ../shared/datasets
datasets:
- name: lego
  format: blender
  path: null
  resamplers: null
  options: {}
  train:
    minutes: 2.5
  trial: {}
  image_size:
  - 200
  - 200
- name: fern
  format: llff
  path: null
  resamplers: null
  options: {}
  train:
    batch_rays: 4096
    step_voxels: 1.0
    resolutions:
    - 64
    - 96
    - 128
    stage_starts:
    - 0.0
    - 0.2
    - 0.5
    minutes: 2.5
  trial:
    init_rotation_deg: 15.0
    init_translation: 0.3
  image_size:
  - 504
  - 378
samplers:
- rand
- randfix
- ORB
- ORBrand
- MSER
- MSERrand
modes:
- pixel
- patch
n_poses:
- 10
- 25
- 45
n_pixels:
- 100
- 500
n_pts:
- 16
- 32
seeds:
- 0
resamplers: null
replicates: 10
iterations: 20
sigma_e: 2.0
trial:
  orb_detector: opencv
field:
  type: grid
  train:
    minutes: 10
    test_views: 10
  checkpoint: null
resources:
  num_cpus: 1.0
  num_gpus: 0.25
  workers: null
  batch_trials: 4
  trials_per_call: 2
  max_retries: 2
  train_num_gpus: 1.0
  stall_seconds: 600.0
results:
  dir: results/field_ladder/baseline
  models: models
mlflow:
  enabled: true
  tracking_uri: null
  experiment: null
