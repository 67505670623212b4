"""orchestrator.estimate: the dry run's per-dataset line a + b x forward passes, and where it comes from."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from orchestrator.estimate import (CALIBRATION_POINTS, TrialCost, busy_cores, calibration_device, calibration_trials,
                                  cost_from_finished, estimate_lines, fit_cost)
from orchestrator.grid import Grid, expand

REPO = Path(__file__).resolve().parents[1]
SMALL = {"splits": ["test"], "resolution": 32, "n_test": 2}
GRID = {"name": "est", "datasets": [{"name": "procedural", "format": "procedural", "options": SMALL},
                                    {"name": "procedural_forward", "format": "procedural", "options": SMALL}],
        "samplers": ["rand"], "modes": ["pixel"], "n_poses": [5, 20], "n_pixels": [50, 400], "n_pts": [8],
        "seeds": [0], "iterations": 3, "field": {"type": "exact"}, "mlflow": {"enabled": False}}


def test_the_fitted_line_recovers_a_linear_cost_and_never_goes_negative():
    x = np.array([1e5, 1e6, 5e6, 1e7])
    cost = fit_cost(x, 0.3 + 2e-7 * x, "rows")
    assert cost.intercept == pytest.approx(0.3) and cost.slope == pytest.approx(2e-7)
    through_origin = fit_cost(x, 2e-7 * x - 0.05 * (x == 1e5), "rows")  # a noisy small trial tilts the intercept below 0
    assert through_origin.intercept == 0.0 and through_origin.slope > 0
    flat = fit_cost(x, np.array([2.0, 1.9, 1.8, 1.7]), "rows")
    assert flat.slope == 0.0 and flat.seconds([1e9])[0] == pytest.approx(1.85)


def test_finished_trials_are_used_only_with_enough_rows_of_two_sizes():
    rows = pd.DataFrame({"dataset": "lego", "forward_passes": [1e6, 2e6] * 6, "wall_seconds": [1.0, 2.0] * 6})
    assert cost_from_finished(rows, "lego").slope == pytest.approx(1e-6)
    assert cost_from_finished(rows.head(9), "lego") is None
    assert cost_from_finished(rows.assign(forward_passes=1e6), "lego") is None
    assert cost_from_finished(rows, "fern") is None


def test_calibration_takes_per_sampler_and_mode_the_smallest_trial_and_the_one_nearest_the_target_size():
    trials = expand(Grid.model_validate({**GRID, "samplers": ["rand", "MSERrand"], "modes": ["pixel", "patch"],
                                          "n_poses": [5, 45, 100], "n_pixels": [100, 500, 1000], "n_pts": [16, 64],
                                          "iterations": 20}))
    sizes = {n_poses * n_pixels * n_pts * 20 for n_poses in (5, 45, 100) for n_pixels in (100, 500, 1000)
             for n_pts in (16, 64)}
    chosen = calibration_trials([t for t in trials if t.dataset.name == "procedural"])
    target = min(sizes, key=lambda s: abs(np.log(s / CALIBRATION_POINTS)))
    assert [(t.params["sampler"], t.params["mode"], t.forward_passes) for t in chosen] == [
        (sampler, mode, size) for sampler in ("rand", "MSERrand") for mode in ("pixel", "patch")
        for size in (min(sizes), target)]


def test_the_estimate_sums_each_datasets_line_over_the_trials_left_per_worker():
    grid = Grid.model_validate(GRID)
    trials = expand(grid)
    rows = pd.DataFrame({"dataset": "procedural", "forward_passes": [1e4, 2e4] * 5, "wall_seconds": [1.0, 2.0] * 5})
    calls = []

    def calibrate(spec, dataset_trials):
        calls.append(spec.name)
        return TrialCost(1.0, 0.0, "calibration")

    lines = estimate_lines(grid, trials, rows, 2, calibrate, lambda spec: None)
    per_trial = {"procedural": [t.forward_passes * 1e-4 for t in trials if t.dataset.name == "procedural"]}
    expected = (sum(per_trial["procedural"]) + 4 * 1.0) / 2 / 3600
    assert lines[0].startswith(f"  estimate: {expected:.2f} h on 2 workers for the 8 trials left")
    assert calls == ["procedural_forward"]  # the dataset with finished rows is not run again
    assert "10 finished trials" in lines[1] and "calibration" in lines[2]
    assert estimate_lines(grid, [], rows, 2, calibrate, lambda spec: None) == ["  estimate: nothing left to run"]
    assert "cannot be timed" in estimate_lines(grid, trials, rows.head(0), 1, lambda s, t: None, lambda spec: None)[0]


def test_a_dry_run_times_calibration_trials_of_the_grid_itself(tmp_path):
    grid = tmp_path / "est.yaml"
    grid.write_text(yaml.safe_dump({**GRID, "results": {"dir": str(tmp_path / "results"), "models": str(tmp_path / "m")}}))
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", str(grid), "--dry-run", "--workers", "1"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "estimate:" in out.stdout and "on 1 worker for the 8 trials left" in out.stdout
    assert out.stdout.count("2 calibration trials now") == 2  # rand pixel's smallest, and its nearest the target size
    assert "timing procedural" in out.stdout  # an info line of the nerfloc logger


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="a busy process needs a second core (the dry run caps them at the CPUs)")
def test_a_dry_run_on_two_local_workers_calibrates_beside_a_busy_process(tmp_path):
    grid = tmp_path / "est.yaml"
    grid.write_text(yaml.safe_dump({**GRID, "datasets": GRID["datasets"][:1],
                                    "results": {"dir": str(tmp_path / "results"), "models": str(tmp_path / "m")}}))
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", str(grid), "--dry-run", "--workers", "2"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "on 2 workers for the 4 trials left" in out.stdout
    assert "beside 1 other process running them" in out.stdout


def test_busy_cores_runs_the_trials_in_other_processes_while_the_block_runs_and_stops_them(tmp_path):
    import multiprocessing

    from orchestrator.fields_cache import scene_for

    grid = Grid(**{**GRID, "datasets": GRID["datasets"][:1]})
    scene = scene_for(grid, grid.datasets[0], "unused", str(tmp_path / "models"))
    with busy_cores(1, scene, expand(grid)[:1]):
        children = multiprocessing.active_children()
        assert len(children) == 1 and children[0].is_alive()
        pid = children[0].pid
    assert multiprocessing.active_children() == []
    with pytest.raises(ProcessLookupError):  # stopped and reaped
        os.kill(pid, 0)
    with busy_cores(0, scene, expand(grid)[:1]):  # none beside a single worker
        assert multiprocessing.active_children() == []


def test_a_busy_process_that_cannot_load_its_scene_does_not_hold_up_the_calibration(tmp_path):
    import time

    from orchestrator.fields_cache import scene_for

    grid = Grid(**{**GRID, "datasets": GRID["datasets"][:1]})
    scene = scene_for(grid, grid.datasets[0], "unused", str(tmp_path / "models"))
    scene = {**scene, "field": {"type": "checkpoint", "location": str(tmp_path / "missing" / "field.pt")}}
    start = time.monotonic()
    with busy_cores(1, scene, expand(grid)[:1], ready_timeout=120):
        waited = time.monotonic() - start
    assert waited < 60  # it failed, said so, and was not waited for


def test_a_dry_run_with_skip_missing_leaves_the_missing_datasets_out_of_the_estimate():
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", "experiments/full_grid.yaml", "--dry-run",
                          "--skip-missing", "--data-root", str(REPO / "no-such-root")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "estimate: nothing left to run" in out.stdout


def test_the_synthetic_timing_field_has_each_datasets_own_training_resolution():
    from orchestrator.grid import load_grid
    from orchestrator.launch import timing_field

    grid = load_grid(REPO / "experiments" / "reproduction.yaml")
    lego, fern = (next(d for d in grid.datasets if d.name == name) for name in ("lego", "fern"))
    assert timing_field(grid, lego).resolution == [160] * 3  # TrainConfig's default stages
    assert timing_field(grid, fern).resolution == [128] * 3  # fern's own train: resolutions [64, 96, 128]


def test_a_dataset_that_cannot_be_timed_takes_the_line_of_a_timed_one_of_its_kind():
    grid = Grid.model_validate({**GRID, "field": {"type": "grid"}, "datasets": [
        {"name": "lego", "format": "blender"}, {"name": "drums", "format": "blender"},
        {"name": "chair", "format": "blender", "train": {"minutes": 3}},  # other training settings: not its kind
        {"name": "fern", "format": "llff"}]})
    trials = expand(grid)
    no_rows = pd.DataFrame({"dataset": [], "forward_passes": [], "wall_seconds": []})
    lines = estimate_lines(grid, trials, no_rows, 1,
                           lambda spec, t: TrialCost(0.5, 1e-6, "calibration") if spec.name == "lego" else None,
                           lambda spec: 1e5)
    by_name = {line.split(":")[0].strip(): line for line in lines[1:]}
    assert "(calibration)" in by_name["lego"]
    assert "0.50 s + 1.000 s per million forward passes (lego's line: drums cannot be timed here)" in by_name["drums"]
    assert "a synthetic render now" in by_name["chair"] and "a synthetic render now" in by_name["fern"]


def test_the_dry_run_calibrates_with_another_cached_field_of_the_scene_when_its_own_is_not_trained(tmp_path):
    from nerfloc_core.fields import GridField, save_field
    from orchestrator.fields_cache import cached_field_of

    models = tmp_path / "models"
    field = GridField([-1.5] * 3, [1.5] * 3, [8, 8, 8], n_features=4, hidden=8)
    save_field(field, models / "procedural-0123456789abcdef" / "field.pt", {"dataset": "procedural", "field_type": "grid"})
    save_field(field, models / "procedural-fedcba9876543210" / "field.pt", {"dataset": "procedural", "field_type": "mlp"})
    assert cached_field_of(str(models), "procedural", "grid") == models / "procedural-0123456789abcdef" / "field.pt"
    assert cached_field_of(str(models), "lego", "grid") is None and cached_field_of("s3://bucket/m", "procedural", "grid") is None
    grid = {**GRID, "datasets": GRID["datasets"][:1], "field": {"type": "grid", "train": {"minutes": 0.1}},
            "results": {"dir": str(tmp_path / "results"), "models": str(models)}}
    (tmp_path / "est.yaml").write_text(yaml.safe_dump(grid))
    out = subprocess.run([sys.executable, "-m", "orchestrator.launch", str(tmp_path / "est.yaml"), "--dry-run", "--workers", "1"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "to train: procedural" in out.stdout
    assert ("2 calibration trials now, with the cached field procedural-0123456789abcdef (other training settings: "
            "this grid's is not trained yet)") in out.stdout


def test_the_calibration_runs_where_the_trials_will(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert calibration_device(0.25) == "cuda"  # a GPU machine: the trials get (a share of) a GPU
    assert calibration_device(0) == "cpu"  # the grid asks for none
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert calibration_device(0.25) == "cpu"


@pytest.mark.slow
def test_a_killed_dry_run_leaves_no_busy_process(tmp_path):
    import signal
    import time

    code = f"""
import sys, time
sys.path.insert(0, {str(REPO)!r}); sys.path.insert(0, {str(REPO / 'tests')!r})
import multiprocessing
from test_estimate import GRID
from orchestrator.estimate import busy_cores
from orchestrator.fields_cache import scene_for
from orchestrator.grid import Grid, expand
if __name__ == "__main__":
    grid = Grid(**{{**GRID, "datasets": GRID["datasets"][:1]}})
    scene = scene_for(grid, grid.datasets[0], "unused", {str(tmp_path / 'models')!r})
    with busy_cores(1, scene, expand(grid)[:1], ready_timeout=120):
        print(multiprocessing.active_children()[0].pid, flush=True)
        time.sleep(600)
"""
    (tmp_path / "dry.py").write_text(code)
    parent = subprocess.Popen([sys.executable, str(tmp_path / "dry.py")], stdout=subprocess.PIPE, text=True)
    child = None
    try:
        child = int(parent.stdout.readline())
        parent.kill()  # SIGKILL: no finally, no terminate() of the busy process
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and alive(child):
            time.sleep(0.2)
        assert not alive(child)
    finally:
        parent.kill()
        if child and alive(child):
            os.kill(child, signal.SIGKILL)


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie left unreaped counts as gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False
