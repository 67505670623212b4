# Does the study's outcome depend on the field? The same grid (experiments/field_ladder_base.yaml:
# the reduced grid, every sampler and mode, 10 replicates, lego and fern) on grid fields trained for
# 2.5, 10 and 40 CPU-minutes; each trial records its field's test PSNRs (field_test_psnr).
#   python -m orchestrator.sensitivity experiments/field_ladder.yaml --data-root ../shared/datasets --only steps_30 minutes_2.5 minutes_40
# (Table 2's setting first, then the rest: add --set 'n_poses=[45]' --set 'n_pixels=[100]' --set 'n_pts=[16]'
# to the first run.)
# The 10-minute rung's trials are the replicates grid's (replicates 0-9): copy them instead of
# rerunning them (a retrained field would be another field under the same key) with
#   python -m orchestrator.snapshot reproduction/replicates/results results/field_ladder/baseline --grid experiments/field_ladder_base.yaml
base: field_ladder_base.yaml
results: results/field_ladder
variants:
  - {name: baseline, note: "grid fields trained for 10 CPU-minutes (the replicates grid's)",
     # their trials predate field_test_psnr: the PSNRs the launch's fields stage printed for them
     recorded_psnr: {lego: {marched: 24.1, n_pts_16: 17.4}, fern: {marched: 20.3, n_pts_16: 20.2}}}
  - {name: steps_30, train: {steps: 30}, note: "grid fields trained for 30 steps only"}
  - {name: minutes_2.5, train: {minutes: 2.5}, note: "grid fields trained for 2.5 CPU-minutes"}
  - {name: minutes_40, train: {minutes: 40}, note: "grid fields trained for 40 CPU-minutes"}
