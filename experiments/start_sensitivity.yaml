# Does pick-and-perturb converge on fern from the reproduction's start, and from which start or
# iteration count does it? Each variant is fern at the Table 2 setting, 20 replicates.
#   python -m orchestrator.sensitivity experiments/start_sensitivity.yaml --data-root ../shared/datasets
base: start_sensitivity_base.yaml
results: results/start_sensitivity
variants:
  - {name: start_15deg, note: "the reproduction's start: training poses perturbed by 15 deg / 0.3, 20 iterations"}
  - {name: start_10deg, trial: {init_rotation_deg: 10.0, init_translation: 0.2}, note: "10 deg / 0.2"}
  - {name: start_5deg, trial: {init_rotation_deg: 5.0, init_translation: 0.1}, note: "5 deg / 0.1 (TrialConfig's default)"}
  - {name: start_2deg, trial: {init_rotation_deg: 2.0, init_translation: 0.04}, note: "2 deg / 0.04"}
  - {name: start_15deg_60it, iterations: 60, note: "15 deg / 0.3 with 60 iterations"}
