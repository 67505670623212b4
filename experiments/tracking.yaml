# Tracking a moving camera on the staged real scenes: every frame of a sequence is a localisation
# at a per-frame budget, every later frame started from the motion model's prediction (the previous
# estimate moved on by the last motion, spread by the motion noise; nerfloc_core.track). lego
# tracks a smooth orbit rendered from its trained field (2 degrees per frame, from test view r for
# replicate r); fern its 20 photos in name order (from the r-th). The budgets: iterations and
# N_poses are both axes, so the grid holds Table 2's setting (45 poses x 100 px x 16 pts x 20
# iterations), a small one (10 poses x 5 iterations) and the two between; the first frame of every
# sequence runs 20 iterations. Every sampler, both modes, 3 replicates.
#   python -m orchestrator.launch experiments/tracking.yaml --data-root ../shared/datasets --skip-missing
# The datasets and field are the replicates grid's (experiments/replicates.yaml), so its trained
# fields are reused. The procedural scene (its own field) is experiments/tracking_procedural.yaml.
name: tracking
description: Tracking sequences on lego (rendered orbit) and fern (its photos), two per-frame budgets and the two between
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]},
     sequence: {kind: views, split: all}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_poses: [10, 45]
n_pixels: [100]
n_pts: [16]
iterations: [5, 20]
seeds: [0]
replicates: 3
sigma_e: 2.0
trial: {orb_detector: opencv}
sequence:
  kind: path
  length: [8]
  first_iterations: 20
  motion_rotation_deg: [2.0]
  motion_translation: [0.05]
  path_rotation_deg: 2.0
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
  dir: results/tracking
  models: models
