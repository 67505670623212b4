# The SSIM patch likelihood (the paper's Section 7) on the reduced grid: experiments/field_ladder_base.yaml
# (N_poses {10, 25, 45} x N_pixels {100, 500} x N_pts {16, 32}, every sampler, lego and fern, 10
# replicates) on the field ladder's 40-minute fields. `ssim` runs patch mode with error_metric ssim
# and is judged against the baseline's cells on the same fields.
#   python -m orchestrator.sensitivity experiments/ssim_reduced.yaml --data-root ../shared/datasets
# The baseline's trials are the field ladder's minutes_40 trials: copy them instead of rerunning them with
#   python -m orchestrator.snapshot results/field_ladder/minutes_40 results/ssim_reduced/baseline --grid results/field_ladder/minutes_40.grid.yaml
base: field_ladder_base.yaml
results: results/ssim_reduced
variants:
  - {name: baseline, train: {minutes: 40}, note: "Eq. 2 (mean absolute difference) in both modes, grid fields trained for 40 CPU-minutes"}
  - {name: ssim, train: {minutes: 40}, modes: [patch], trial: {error_metric: ssim},
     note: "patch mode scored by SSIM per 3x3 patch, on the same fields"}
