# Two commits' trials against each other (benchmarks/compare_outcomes.py; BENCHMARKS.md, "On the AVX2
# EPYC"): 288 trials, lego and fern, every sampler and mode at the paper grid's smallest and largest
# sizes, one seed, so that a change meant to keep every number can be shown to keep them:
#   (cd /tmp/before && python -m orchestrator.launch /path/to/benchmarks/outcome_check.yaml --results /tmp/oc_before ...)
#   python -m orchestrator.launch benchmarks/outcome_check.yaml --results /tmp/oc_after ...
#   python benchmarks/compare_outcomes.py /tmp/oc_before /tmp/oc_after
# (with --data-root, --models and --no-mlflow as usual; --set field.train.minutes=40 --set
# field.train.test_views=10 reuses the field ladder's 40-minute fields).
name: outcome_check
description: The paper grid's corners on lego and fern, to compare two commits' outcomes
data_root: ../shared/datasets
datasets:
  - {name: lego, format: blender, image_size: [200, 200]}
  - {name: fern, format: llff, image_size: [504, 378], trial: {init_rotation_deg: 15.0, init_translation: 0.3},
     train: {batch_rays: 4096, step_voxels: 1.0, resolutions: [64, 96, 128], stage_starts: [0.0, 0.2, 0.5]}}
samplers: [rand, randfix, ORB, ORBrand, MSER, MSERrand]
modes: [pixel, patch]
n_pixels: [100, 1000]
n_pts: [16, 64]
n_poses: [5, 45, 100]
seeds: [0]
iterations: 20
sigma_e: 2.0
trial: {orb_detector: opencv}
field:
  type: grid
results:
  dir: results/outcome_check
  models: models
