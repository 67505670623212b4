# The paper's study on the real scenes: every sampler, mode, N_pixels, N_pts and N_poses
# value of the paper's grid (Section 5), three seeds per cell, on every staged real scene.
#   python -m orchestrator.launch experiments/reproduction.yaml --data-root ../shared/datasets --skip-missing
# Staged here: lego (nerf_synthetic, 200x200) and fern (nerf_llff_data, images_8, 504x378); drums,
# chair and flower run wherever a user has them. Results and report: results/reproduction/, compared
# with the paper in REPRODUCTION.md. Relaunching resumes: add seeds to grow it.
name: reproduction
description: The paper's grid on the real scenes, three seeds per cell
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}   # the staged lego is 200x200 already
  - {name: drums, format: blender}
  - {name: chair, format: blender}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: &forward_facing_train {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
  - {name: flower, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: *forward_facing_train}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100, 500, 1000]
n_pts: [16, 32, 64]
n_poses: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 100]
seeds: [0, 1, 2]   # seeds 1 and 2: lego's second and third query views; fern's same view with new particles, then its view 2 (REPRODUCTION.md)
iterations: 20
sigma_e: 2.0
trial: {orb_detector: opencv}   # ORB as cv2.ORB_create(nfeatures=N) with OpenCV's defaults (REPRODUCTION.md)
field:
  type: grid
  train:
    minutes: 10        # per dataset, one CPU core each (CPU time)
    test_views: 10     # final PSNR evaluation on this many test views
resources:
  num_cpus: 1
  num_gpus: 0.25
  train_num_gpus: 1
  trials_per_call: 2
results:
  dir: results/reproduction
  models: models
