# Real scenes: lego (Blender, 200x200) and fern (LLFF images_8, NDC), each with a grid field
# trained once by the launch's fields stage (cached under results.models, reused later).
#   python -m orchestrator.launch experiments/real_data.yaml --data-root ../shared/datasets
# Data root: --data-root, else $NERFLOC_DATA_ROOT, else data_root below. A small training budget
# for CI or a first look: --set field.train.minutes=1 (or --set field.train.steps=200).
name: real_data
description: All six samplers on lego and fern with trained grid fields
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}   # the staged lego is 200x200 already
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     options: {factor: 8},   # forward-facing: settings measured best in BENCHMARKS.md, "Training"
     train: {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100]
n_pts: [16, 64]
n_poses: [10, 50]
seeds: [0, 1, 2]
iterations: 20
trial: {orb_detector: opencv}   # ORB as cv2.ORB_create(nfeatures=N) with OpenCV's defaults (REPRODUCTION.md)
field:
  type: grid
  train:
    minutes: 10        # per dataset, on 2 CPU cores
    test_views: 10     # final PSNR evaluation on this many test views
resources:
  num_cpus: 1
  num_gpus: 0.25
  train_num_gpus: 1
  trials_per_call: 4
results:
  dir: results/real_data
  models: models
