"""orchestrator.estimate: the dry run's per-dataset line a + b x forward passes, and where it comes from."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from orchestrator.estimate import (CALIBRATION_POINTS, TrialCost, beyond_lines, calibration_costs, calibration_groups,
                                   cost_from_finished, estimate_lines, fit_cost)
from orchestrator.placement import Pending
from orchestrator.recorder import scratch_recorder
from orchestrator.storage import ResultStore
from orchestrator.grid import Grid, expand

REPO = Path(__file__).resolve().parents[1]
SMALL = {"splits": ["test"], "resolution": 32, "n_test": 2}
GRID = {"name": "est", "datasets": [{"name": "procedural", "format": "procedural", "options": SMALL},
                                    {"name": "procedural_forward", "format": "procedural", "options": SMALL}],
        "samplers": ["rand"], "modes": ["pixel"], "n_poses": [5, 20], "n_pixels": [50, 400], "n_pts": [8],
        "seeds": [0], "iterations": 3, "field": {"type": "procedural"}, "mlflow": {"enabled": False}}


def test_the_fitted_line_recovers_a_linear_cost_and_never_goes_negative():
    x = np.array([1e5, 1e6, 5e6, 1e7])
    cost = fit_cost(x, 0.3 + 2e-7 * x, "rows")
    assert cost.intercept == pytest.approx(0.3) and cost.slope == pytest.approx(2e-7)
    through_origin = fit_cost(x, 2e-7 * x - 0.05 * (x == 1e5), "rows")  # a noisy small trial tilts the intercept below 0
    assert through_origin.intercept == 0.0 and through_origin.slope > 0
    flat = fit_cost(x, np.array([2.0, 1.9, 1.8, 1.7]), "rows")
    assert flat.slope == 0.0 and flat.seconds([1e9])[0] == pytest.approx(1.85)
    one_size = fit_cost([1e6, 1e6], [1.0, 3.0], "rows")
    assert one_size.intercept == 0.0 and one_size.slope == pytest.approx(2e-6)


def test_finished_trials_are_used_only_with_enough_rows_of_sizes_a_factor_of_two_apart_reaching_those_left():
    rows = pd.DataFrame({"dataset": "lego", "forward_passes": [1e6, 2e6] * 6, "wall_seconds": [1.0, 2.0] * 6})
    assert cost_from_finished(rows, "lego", 4e6).slope == pytest.approx(1e-6)
    assert cost_from_finished(rows, "lego", 4.1e6) is None  # trials left beyond twice the largest finished
    assert cost_from_finished(rows.head(9), "lego", 2e6) is None
    assert cost_from_finished(rows.assign(forward_passes=1e6), "lego", 1e6) is None
    near = rows.assign(forward_passes=[1.44e6, 1.4256e6] * 6)  # Table 2's pixel and patch trials: no line
    assert cost_from_finished(near, "lego", 1.44e6) is None
    assert cost_from_finished(rows, "fern", 2e6) is None
    frames = rows.assign(forward_passes=rows["forward_passes"] * 4, wall_seconds=rows["wall_seconds"] * 4, sequence_length=4)
    assert cost_from_finished(frames, "lego", 2e6).slope == pytest.approx(1e-6)  # a tracking trial's line is per frame


def test_calibration_takes_per_sampler_and_mode_its_smallest_and_nearest_the_target_size_in_batches_of_one_size():
    trials = expand(Grid.model_validate({**GRID, "samplers": ["rand", "MSERrand"], "modes": ["pixel", "patch"],
                                          "n_poses": [5, 45, 100], "n_pixels": [100, 500, 1000], "n_pts": [16, 64],
                                          "seeds": [0, 1, 2], "iterations": 20}))
    sizes = {n_poses * n_pixels * n_pts * 20 for n_poses in (5, 45, 100) for n_pixels in (100, 500, 1000)
             for n_pts in (16, 64)}
    target = min(sizes, key=lambda s: abs(np.log(s / CALIBRATION_POINTS)))
    groups = calibration_groups([t for t in trials if t.dataset.name == "procedural"], batch=4)
    assert sorted((g[0].params["sampler"], g[0].params["mode"], g[0].forward_passes) for g in groups) == sorted(
        (sampler, mode, size) for sampler in ("rand", "MSERrand") for mode in ("pixel", "patch")
        for size in (min(sizes), target))
    assert [g[0].forward_passes for g in groups] == sorted(g[0].forward_passes for g in groups)  # smallest first
    for group in groups:  # one size a batch: the three seeds, the first again
        assert len(group) == 4 and len({t.forward_passes for t in group}) == 1
        assert [t.params["seed"] for t in group] == [0, 1, 2, 0]


def outcome(seconds: float, status: str = "ok") -> dict:
    return {"worker": "w", "status": status, "metrics": {"wall_seconds": seconds},
            "error_message": None if status == "ok" else "ValueError: no field\n  traceback"}


def test_the_calibration_fits_each_dataset_on_its_timed_trials_and_not_on_the_warm_ups():
    trials = expand(Grid.model_validate(GRID))
    small, large = (next(t for t in trials if t.dataset.name == "procedural" and t.forward_passes == size)
                    for size in (5 * 50 * 8 * 3, 20 * 400 * 8 * 3))
    forward = next(t for t in trials if t.dataset.name == "procedural_forward")
    specs = {"procedural~0~0": small, "procedural~1~0": large, "procedural_forward~0~0": forward}
    outcomes = {"warm-up~procedural~0~0": outcome(99.0),  # detections, compiling: not counted
                "procedural~0~0": outcome(1.0 + 1e-5 * small.forward_passes),
                "warm-up~procedural~1~0": outcome(99.0),
                "procedural~1~0": outcome(1.0 + 1e-5 * large.forward_passes),
                "procedural_forward~0~0": outcome(0.0, "failed")}
    costs = calibration_costs(["procedural", "procedural_forward"], specs, outcomes, 2)
    assert costs["procedural"].intercept == pytest.approx(1.0) and costs["procedural"].slope == pytest.approx(1e-5)
    assert costs["procedural"].source == "2 calibration trials now on 2 workers"
    assert costs["procedural_forward"] == "its calibration trials failed: ValueError: no field"


@pytest.mark.parametrize("mlflow", [True, False])
def test_a_calibration_records_its_outcomes_as_a_launch_does_in_a_temporary_location(mlflow, capsys):
    """Its trials share the CPU with the driver's Parquet and MLflow recording as a launch's do."""
    grid = Grid.model_validate({**GRID, "mlflow": {"enabled": True}})
    specs = expand(grid)[:2]
    with scratch_recorder(grid, len(specs), mlflow) as recorder:
        folder = Path(recorder.store.location)
        for spec in specs:
            done = {"trial_id": spec.trial_id, "status": "ok", "error_message": None, "iterations": [],
                    "metrics": {"query_view": 0, "error_pct": 1.0, "forward_passes": 10, "wall_seconds": 0.1}}
            recorder.add(spec, Pending(spec.trial_id, spec.field_key, spec.params, 1), done)
        recorder.flush()
        assert sorted(ResultStore(str(folder)).trials()["trial_id"]) == sorted(s.trial_id for s in specs)
        recorder.last_line -= 60  # a launch's recorder would print a progress line now
        recorder.tick()
        assert "trials:" not in capsys.readouterr().out  # a dry run's output has none
        tracker = recorder.tracker
    assert not folder.exists()  # nothing left behind
    assert (tracker is not None) == mlflow and (not mlflow or (tracker.logged == 2 and tracker.error is None))


def test_what_a_calibration_spends_beyond_its_trials_lines_counts_once_for_the_launch():
    trials = expand(Grid.model_validate(GRID))
    trial, forward = trials[0], trials[-1]  # 3 iterations: a warm-up is a third of its trial
    line = TrialCost(1.0, 1e-5, "calibration")
    specs = {"warm-up~procedural~0~0": trial, "procedural~0~0": trial, "procedural_forward~0~0": forward}
    steady = (1.0 + 1e-5 * trial.forward_passes / 3) + (1.0 + 1e-5 * trial.forward_passes)
    costs = {"procedural": line, "procedural_forward": "its calibration trials failed: ..."}
    assert forward.dataset.name == "procedural_forward" and beyond_lines(30.0, 2, costs, specs) == pytest.approx(30.0 - steady / 2)
    assert beyond_lines(0.5, 1, costs, specs) == 0.0  # never below nothing


def test_the_estimate_sums_each_datasets_line_over_the_trials_left_per_worker_and_says_what_it_cannot_time():
    grid = Grid.model_validate(GRID)
    trials = expand(grid)
    left = {name: [t for t in trials if t.dataset.name == name] for name in ("procedural", "procedural_forward")}
    costs = {"procedural": TrialCost(1.0, 1e-4, "calibration"), "procedural_forward": TrialCost(0.5, 0.0, "rows")}
    lines = estimate_lines(grid, left, costs, 2, 30.0)
    expected = 30.0 + (sum(1.0 + 1e-4 * t.forward_passes for t in left["procedural"]) + 4 * 0.5) / 2
    assert lines[0].startswith(f"  estimate: {expected / 3600:.2f} h ({expected:,.0f} s) on 2 workers for the 8 trials left")
    assert "plus 30 s to start Ray and the workers, load the scenes and warm up" in lines[0]
    assert "(calibration)" in lines[1] and "0.50 s + 0.000 s per million forward passes (rows)" in lines[2]
    untimed = estimate_lines(grid, left, {**costs, "procedural_forward": "its data is missing"}, 1, 0.0)
    assert "for the 4 trials left that can be timed, of 8" in untimed[0]
    assert untimed[2] == "    procedural_forward: 4 trials, not timed (its data is missing)"
    assert estimate_lines(grid, {}, costs, 2, 0.0) == ["  estimate: nothing left to run"]
    none = estimate_lines(grid, left, dict.fromkeys(left, "its data is missing"), 1, 0.0)
    assert none[0] == "  estimate: none (no dataset can be timed here):"


def test_a_dry_run_times_calibration_trials_of_the_grid_on_the_launchs_workers(tmp_path):
    grid = tmp_path / "est.yaml"
    grid.write_text(yaml.safe_dump({**GRID, "results": {"dir": str(tmp_path / "results"), "models": str(tmp_path / "m")}}))
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", str(grid), "--dry-run", "--workers", "2"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "grid est: 8 trials" in out.stdout and "(0 trials already done)" in out.stdout
    assert "on 2 workers for the 8 trials left" in out.stdout and "s to start Ray and the workers, load the scenes and warm up" in out.stdout
    # per dataset: the smallest trial and the one nearest the target size, 4 trials a batch, each after its warm-up
    assert out.stdout.count("calibration trials now on 2 workers") == 2, out.stdout
    assert "dry run: timing procedural, procedural_forward" in out.stdout  # an info line of the nerfloc logger


def test_a_dry_run_with_skip_missing_leaves_the_missing_datasets_out_of_the_estimate():
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", "experiments/full_grid.yaml", "--dry-run",
                          "--skip-missing", "--data-root", str(REPO / "no-such-root")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "estimate: nothing left to run" in out.stdout


def test_a_dry_run_says_which_datasets_it_cannot_time_and_starts_no_ray(tmp_path):
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", "experiments/full_grid.yaml", "--dry-run",
                          "--data-root", str(tmp_path / "no-such-root"), "--results", str(tmp_path / "results")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "estimate: none (no dataset can be timed here):" in out.stdout
    assert "    lego: 3,564 trials, not timed (its data is missing)" in out.stdout
    assert "timing" not in out.stdout and "Ray" not in out.stdout + out.stderr
