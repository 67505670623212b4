# The paper's Section 7 asks whether an SSIM patch likelihood does better than Eq. 2's pixel
# differences. Each variant is experiments/ssim_base.yaml (Table 2 setting, lego and fern, 10
# replicates); `ssim` runs patch mode with error_metric ssim and is shown beside the baseline's
# pixel cells.
#   python -m orchestrator.sensitivity experiments/ssim.yaml --data-root ../shared/datasets
# The baseline's trials are the replicates grid's: copy them instead of rerunning them with
#   python -m orchestrator.snapshot reproduction/replicates/results results/ssim/baseline --grid experiments/ssim_base.yaml
base: ssim_base.yaml
results: results/ssim
variants:
  - {name: baseline, note: "Eq. 2 (mean absolute difference) in both modes"}
  - {name: ssim, modes: [patch], trial: {error_metric: ssim}, note: "patch mode scored by SSIM per 3x3 patch"}
