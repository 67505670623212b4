# The paper's ambiguities, measured (REPRODUCTION.md): each variant is the Table 2 setting with one
# reading changed, on the datasets it concerns.
#   python -m orchestrator.sensitivity experiments/sensitivity.yaml --data-root ../shared/datasets
base: sensitivity_base.yaml
results: results/sensitivity
variants:
  - {name: baseline, note: "the defaults: Eq. 2 as written (mean absolute difference), rank-only resampling, ORB with OpenCV's defaults; forward-facing start 15 deg / 0.3 (the grids' choice, REPRODUCTION.md)"}
  # forward-facing start: "perturbing the poses in the dataset with various rotation and translations" (Section 4)
  - {name: spread_5deg, datasets: [fern], trial: {init_rotation_deg: 5.0, init_translation: 0.1}, note: "initial particles: training poses perturbed by 5 deg / 0.1 (TrialConfig's default)"}
  - {name: spread_10deg, datasets: [fern], trial: {init_rotation_deg: 10.0, init_translation: 0.2}, note: "10 deg / 0.2"}
  - {name: spread_20deg, datasets: [fern], trial: {init_rotation_deg: 20.0, init_translation: 0.4}, note: "20 deg / 0.4"}
  - {name: spread_30deg, datasets: [fern], trial: {init_rotation_deg: 30.0, init_translation: 0.6}, note: "30 deg / 0.6"}
  # resampling on the weights' values: Algorithm 1 "sample poses based on weights"; sigma_e "controls the weighting"
  - {name: weighted, trial: {resampling: weighted}, note: "CEM statistics weighted by w; pick-and-perturb parents drawn in proportion to w"}
  # Eq. 2 (square root of a square: absolute difference) against the text's "mean square error"
  - {name: mse, trial: {error_metric: mse}, note: "e_ave as the mean squared difference"}
  # ORB keypoints: the strongest N of a large low-threshold detection against OpenCV's ORB_create(nfeatures=N) defaults
  - {name: orb_strongest, samplers: [ORB, ORBrand], trial: {orb_detector: strongest}, note: "the strongest N of one 5000-keypoint detection with lower thresholds (edge 8, FAST 10), TrialConfig's default"}
  # CEM's elite and a variance floor (collapse is what fails small N_poses)
  - {name: elite_0.1, datasets: [lego], trial: {cem_elite_fraction: 0.1}, note: "CEM elite: best 10%"}
  - {name: elite_0.4, datasets: [lego], trial: {cem_elite_fraction: 0.4}, note: "CEM elite: best 40%"}
  - {name: cem_floor, datasets: [lego], trial: {cem_min_std_deg: 2.0, cem_min_std_radius: 0.05}, note: "CEM deviations floored at 2 deg (theta, phi) and 0.05 (r)"}
  # pick-and-perturb's steps
  - {name: perturb_half, datasets: [fern], trial: {perturb_rotation_deg: 1.0, perturb_translation: 0.01}, note: "pick-and-perturb steps 1 deg / 0.01"}
  - {name: perturb_double, datasets: [fern], trial: {perturb_rotation_deg: 4.0, perturb_translation: 0.04}, note: "pick-and-perturb steps 4 deg / 0.04"}
