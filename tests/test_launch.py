"""Launch end to end on a local Ray: Parquet and MLflow complete, resume after SIGKILL, one launch at a time."""

from __future__ import annotations

import json
import os
import signal

import pytest

from orchestrator.grid import expand, load_grid
from orchestrator.storage import ResultStore
from orchestrator_support import parquet_rows, run, small_grid, start, stop_group, trial_runs, wait_for

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return str(tmp_path_factory.mktemp("models"))


def test_quickstart_axes_end_to_end_then_a_relaunch_runs_nothing(tmp_path, models):
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), models)
    trials = expand(load_grid(grid))
    assert len(trials) == 6 * 2 * 2 * 2  # samplers x modes x pose counts x seeds of the quickstart

    out = run("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress")
    assert out.returncode == 0, out.stdout + out.stderr
    store = ResultStore(results)
    table = store.read("trials").to_pandas()
    assert len(table) == len(trials) and set(table["trial_id"]) == {t.trial_id for t in trials}
    assert (table["status"] == "ok").all() and table["error_pct"].notna().all()
    assert len(store.iterations()) == len(trials) * 4
    runs = trial_runs(f"sqlite:///{results / 'mlflow.db'}", "quickstart")
    assert sorted(r.data.tags["nerfloc.trial_id"] for r in runs) == sorted(table["trial_id"])
    assert len({r.data.tags["mlflow.parentRunId"] for r in runs}) == 1
    assert {"sampler", "mode", "n_poses", "seed"} <= set(runs[0].data.params)

    again = run("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress")
    assert again.returncode == 0 and f"{len(trials)} already done or skipped, 0 to run" in again.stdout
    assert parquet_rows(results) == len(trials)


def test_sigkill_mid_grid_then_relaunch_gives_every_trial_once_and_a_second_launch_is_refused(tmp_path, models):
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), models, seeds=[0, 1, 2, 3], iterations=6,
                      resources={"num_cpus": 1, "trials_per_call": 1})
    n_trials = len(expand(load_grid(grid)))
    driver = start("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", "--no-mlflow",
                   log=tmp_path / "driver.log")
    try:
        lock = results / "LOCK"
        wait_for(lambda: lock.exists() and json.loads(lock.read_text() or "{}").get("pid") == driver.pid, 120, "the lock")
        second = run("orchestrator.launch", str(grid), "--no-aggregate", "--no-mlflow")
        assert second.returncode == 4 and f"in use by another launch (host" in second.stderr
        assert f"pid {driver.pid}" in second.stderr
        wait_for(lambda: parquet_rows(results) >= 5, 180, "the first trials")
        os.kill(driver.pid, signal.SIGKILL)
    finally:
        stop_group(driver)
    written = parquet_rows(results)
    assert 5 <= written < n_trials, (tmp_path / "driver.log").read_text()

    out = run("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", "--no-mlflow")
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"{written} already done or skipped, {n_trials - written} to run" in out.stdout
    ids = ResultStore(results).read("trials").to_pandas()["trial_id"]
    assert len(ids) == n_trials and ids.is_unique


def test_real_data_grid_trains_each_field_once_and_a_later_launch_reuses_it(tmp_path, data_root):
    small = ["field.train.steps=10", "field.train.batch_rays=1024", "field.train.resolutions=[32]",
             "field.train.stage_starts=[0.0]", "field.train.test_views=1", "field.train.eval_pts=[16]", "samplers=[MSERrand]", "modes=[pixel]", "n_pts=[16]", "n_poses=[10]",
             "seeds=[0]", "iterations=3", f"results.models={tmp_path / 'models'}"]
    args = ["orchestrator.launch", "experiments/real_data.yaml", "--data-root", str(data_root), "--no-aggregate",
            "--no-progress", "--no-mlflow", *(f"--set={s}" for s in small)]
    first = run(*args, "--results", str(tmp_path / "first"), timeout=600)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "fields stage: trained 2 field(s)" in first.stdout
    assert sorted(p.parent.name.split("-")[0] for p in (tmp_path / "models").glob("*/field.pt")) == ["fern", "lego"]
    trials = ResultStore(tmp_path / "first").trials()
    assert sorted(trials["dataset"]) == ["fern", "lego"] and (trials["status"] == "ok").all()

    second = run(*args, "--results", str(tmp_path / "second"), timeout=600)
    assert second.returncode == 0 and "fields stage" not in second.stdout
    again = ResultStore(tmp_path / "second").trials()
    assert sorted(again["trial_id"]) == sorted(trials["trial_id"])
    assert sorted(again["error_pct"]) == sorted(trials["error_pct"])  # same fields, same seeds, same errors
