"""Launch end to end on a local Ray: Parquet and MLflow complete, resume after SIGKILL, one launch at a time."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
import torch

from orchestrator.fields_cache import scene_for
from orchestrator.grid import expand, load_grid
from orchestrator.runner import LocaliseRunner
from orchestrator.storage import ResultStore
from orchestrator_support import (MODELS, descendants, is_loopback, listening_sockets, parquet_rows, run, small_grid,
                                  start, stop_group, trial_runs, wait_for)
from test_dashboard import check_dashboard


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    """The small procedural scene with its exact field, as a worker loads it (from the tests' cache)."""
    grid = load_grid(small_grid(tmp_path_factory.mktemp("grid"), "unused"))
    return LocaliseRunner().load(scene_for(grid, grid.datasets[0], ".", MODELS), "cpu")


def test_batched_trials_give_the_outcomes_of_trials_run_one_by_one(loaded):
    trials = [(f"t{i}", {"dataset": "procedural", "sampler": sampler, "mode": mode, "n_poses": 6, "n_pixels": 27,
                         "n_pts": 8, "iterations": 3, "seed": i})
              for i, (sampler, mode) in enumerate([("rand", "pixel"), ("MSER", "patch"), ("ORBrand", "pixel")])]
    one_by_one = LocaliseRunner(batch_trials=1).run(loaded, trials, "cpu")
    batched = LocaliseRunner(batch_trials=3).run(loaded, trials, "cpu")
    assert [o["status"] for o in one_by_one + batched] == ["ok"] * 6
    for single, batch in zip(one_by_one, batched):
        assert single["trial_id"] == batch["trial_id"] and single["iterations"] == batch["iterations"]
        assert {k: v for k, v in single["metrics"].items() if k != "wall_seconds"} == \
            {k: v for k, v in batch["metrics"].items() if k != "wall_seconds"}


def test_a_failing_trial_is_an_outcome_not_an_exception(loaded):
    bad = {"dataset": "procedural", "n_poses": 6, "n_pixels": 20, "n_pts": 8, "iterations": 2, "query_view": 99}
    [outcome] = LocaliseRunner().run(loaded, [("t", bad)], "cpu")
    assert outcome["status"] == "failed" and "query_view 99" in outcome["error_message"]


def test_more_pixels_than_the_image_has_fail_the_trial_naming_both(loaded):
    field, dataset = loaded
    pixels = dataset.camera.height * dataset.camera.width
    trial = {"dataset": "procedural", "n_poses": 6, "n_pixels": pixels + 1, "n_pts": 8, "iterations": 2, "seed": 0}
    [outcome] = LocaliseRunner().run(loaded, [("t", trial)], "cpu")
    assert outcome["status"] == "failed"
    assert f"n_pixels {pixels + 1} is more than the 40x40 = {pixels} pixels" in outcome["error_message"]


def test_results_that_become_unwritable_mid_launch_are_written_elsewhere_and_said_so(tmp_path, monkeypatch, capsys):
    from orchestrator.recorder import Recorder
    from orchestrator.placement import Pending

    monkeypatch.chdir(tmp_path)
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    specs = expand(load_grid(small_grid(tmp_path, str(tmp_path / "results"))))[:2]
    recorder = Recorder(store, None, "launch-1", "exact", 2, progress=False)
    for spec in specs:
        outcome = {"trial_id": spec.trial_id, "status": "ok", "error_message": None, "iterations": [],
                   "metrics": {"error_pct": 1.0, "forward_passes": 10}}
        recorder.add(spec, Pending(spec.trial_id, spec.field_key, spec.params, 1), outcome)
        if spec is specs[0]:
            recorder.flush()
            (tmp_path / "results" / "trials").rename(tmp_path / "moved")
            (tmp_path / "results" / "trials").write_text("no longer a folder")
    recorder.close()
    fallback = tmp_path / "nerfloc-unsaved-launch-1"
    assert recorder.fallback == str(fallback) and f"this launch's results go to {fallback}" in capsys.readouterr().err
    assert list(ResultStore(fallback).trials()["trial_id"]) == [specs[1].trial_id]


def test_a_field_with_nan_weights_fails_its_trials_with_a_message(tmp_path):
    import torch

    from nerfloc_core.fields.grid import GridField
    from nerfloc_core.fields.io import save_field
    from orchestrator.grid import DatasetSpec
    from orchestrator.runner import load_scene_field
    from orchestrator.scene import Scene

    field = GridField([-1.5] * 3, [1.5] * 3, [8] * 3)
    with torch.no_grad():
        next(field.parameters()).view(-1)[0] = float("nan")
    path = save_field(field, tmp_path / "field.pt")
    with pytest.raises(ValueError, match=r"field .*field\.pt has non-finite \(NaN or inf\) weights in "):
        load_scene_field(Scene("key", DatasetSpec(name="procedural", format="procedural"), ".", str(path)), "cpu")


def test_a_trial_whose_errors_are_not_finite_fails_with_a_message(loaded):
    from nerfloc_core.fields.base import Field

    class NanField(Field):  # a field that renders NaN colours
        def forward(self, points, view_dirs):
            return torch.full_like(points, float("nan")), torch.ones(points.shape[0])

    field, dataset = loaded
    trial = {"dataset": "procedural", "n_poses": 6, "n_pixels": 20, "n_pts": 8, "iterations": 2, "seed": 0}
    [outcome] = LocaliseRunner().run((NanField(), dataset), [("t", trial)], "cpu")
    assert outcome["status"] == "failed" and "rendered non-finite colours" in outcome["error_message"], outcome


def test_a_result_with_a_non_finite_error_is_a_failure():
    from types import SimpleNamespace

    from orchestrator.runner import METRICS, success

    result = SimpleNamespace(**{k: 1.0 for k in METRICS}, iterations=[])
    assert success("t", result)["status"] == "ok"
    result.error_pct = float("nan")  # e.g. a scene scaled by 1 / 0
    outcome = success("t", result)
    assert outcome["status"] == "failed" and "non-finite result {'error_pct': nan}" in outcome["error_message"]


@pytest.mark.slow
def test_quickstart_axes_end_to_end_then_a_relaunch_runs_nothing(tmp_path):
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), resources={"num_cpus": 1, "trials_per_call": 4,
                                                                 "batch_trials": 2})
    trials = expand(load_grid(grid))
    assert len(trials) == 6 * 2 * 2 * 2  # samplers x modes x pose counts x seeds of the quickstart

    out = run("orchestrator.launch", str(grid), "--no-progress")
    assert out.returncode == 0, out.stdout + out.stderr
    assert (results / "report" / "index.html").is_file()  # the launch's own aggregation stage
    check_dashboard(results, tmp_path / "report")  # the full report from these results, in Chromium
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


@pytest.mark.slow
def test_a_local_launch_listens_on_loopback_only(tmp_path):
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), samplers=["rand"], modes=["pixel"], seeds=[0, 1, 2], iterations=20,
                      resources={"num_cpus": 1, "trials_per_call": 1})
    driver = start("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", "--no-mlflow",
                   log=tmp_path / "driver.log")
    seen = set()
    try:
        while driver.poll() is None:  # the listeners of this launch's processes only, sampled as they come and go
            seen |= listening_sockets(descendants(driver.pid))
            time.sleep(0.2)
    finally:
        stop_group(driver)
    log = (tmp_path / "driver.log").read_text()
    assert driver.returncode == 0, log
    names = " ".join(name for name, _, _ in seen)
    assert "gcs_server" in names and "raylet" in names and "ray::TrialWorker" in names, seen
    assert not {s for s in seen if not is_loopback(s[1])}, f"listening beyond loopback: {sorted(seen)}"


@pytest.mark.slow
def test_resources_no_node_can_give_fail_at_once_naming_the_setting(tmp_path):
    cpus = os.cpu_count()
    grid = small_grid(tmp_path, str(tmp_path / "results"), samplers=["rand"], modes=["pixel"],
                      resources={"num_cpus": cpus + 2})
    out = run("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert f"resources.num_cpus is {cpus + 2}, but the largest node of the cluster has {cpus} CPUs" in out.stderr
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path / 'results' / 'mlflow.db'}")
    [launch] = client.search_runs([client.get_experiment_by_name("quickstart").experiment_id])
    assert launch.info.status == "FAILED"  # a launch that ended in an error is no FINISHED run


@pytest.mark.slow
def test_a_launch_whose_trials_all_failed_or_whose_aggregate_failed_exits_non_zero(tmp_path):
    one = {"samplers": ["rand"], "modes": ["pixel"], "n_poses": [10], "seeds": [0]}
    failing = small_grid(tmp_path, str(tmp_path / "failing"), trial={"query_view": 99},
                         resources={"max_retries": 0}, **one)
    out = run("orchestrator.launch", str(failing), "--no-progress", "--no-mlflow")
    assert out.returncode == 5 and "every trial of this launch failed (1)" in out.stderr, out.stdout + out.stderr
    assert "Failed trials" in (tmp_path / "failing" / "report" / "report.md").read_text()  # aggregated all the same

    (tmp_path / "fine").mkdir()
    (tmp_path / "fine" / "report").write_text("a file where the report folder goes")
    out = run("orchestrator.launch", str(small_grid(tmp_path, str(tmp_path / "fine"), **one)), "--no-progress",
              "--no-mlflow")
    assert out.returncode == 6 and "aggregate: failed" in out.stdout, out.stdout + out.stderr
    assert (ResultStore(tmp_path / "fine").trials()["status"] == "ok").all()


@pytest.mark.slow
def test_a_launch_without_progress_says_why(tmp_path):
    grid = small_grid(tmp_path, str(tmp_path / "results"), samplers=["rand"], modes=["pixel"], n_poses=[10], seeds=[0],
                      iterations=1000, resources={"num_cpus": 1, "stall_seconds": 1})
    out = run("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", "--no-mlflow")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "warning: no progress for 1 s: 0 of 1 workers running, 0 calls" in out.stderr  # while the worker starts
    assert "1 workers not started yet" in out.stderr
    assert "1 of 1 workers running, 1 calls of up to 4 trials running, 0 trials queued" in out.stderr  # its trial
    assert "the running trials have taken longer than 1 s so far" in out.stderr


@pytest.mark.slow
def test_a_relaunch_sets_unreadable_parts_aside_and_reruns_their_trials(tmp_path):
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), samplers=["rand"], modes=["pixel"], n_poses=[10])
    args = ("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", "--no-mlflow")
    assert run(*args).returncode == 0
    parts = sorted((results / "trials").glob("*.parquet"))
    for part in parts:
        part.write_bytes(part.read_bytes()[:-20])  # truncated: no footer
    out = run(*args)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stderr.count("warning: unreadable part file set aside in quarantine/") == len(parts)
    assert "0 already done or skipped, 2 to run" in out.stdout
    assert sorted(p.name for p in (results / "quarantine" / "trials").iterdir()) == [p.name for p in parts]
    assert len(ResultStore(results).trials()) == 2


@pytest.mark.slow
def test_sigkill_mid_grid_then_relaunch_gives_every_trial_once_and_a_second_launch_is_refused(tmp_path):
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), seeds=[0, 1], iterations=12, n_pixels=[200], n_pts=[32],
                      resources={"num_cpus": 1, "trials_per_call": 1})  # trials long enough to be killed mid-grid
    n_trials = len(expand(load_grid(grid)))
    driver = start("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", log=tmp_path / "driver.log")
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

    out = run("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress")
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"{written} already done or skipped, {n_trials - written} to run" in out.stdout
    ids = ResultStore(results).read("trials").to_pandas()["trial_id"]
    assert len(ids) == n_trials and ids.is_unique
    uri = f"sqlite:///{results / 'mlflow.db'}"
    logged = [r.data.tags["nerfloc.trial_id"] for r in trial_runs(uri, "quickstart")
              if r.data.tags.get("nerfloc.complete") == "true"]
    assert len(logged) == len(set(logged)) and set(logged) <= set(ids)  # MLflow holds what Parquet holds, once
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("quickstart").experiment_id], max_results=1000)
    assert not [r for r in runs if r.info.status == "RUNNING"]  # the killed launch's runs were closed


@pytest.mark.slow
def test_real_data_grid_trains_each_field_once_and_later_launches_find_them(tmp_path, data_root):
    small = ["field.train.steps=10", "field.train.batch_rays=1024", "field.train.resolutions=[32]",
             "field.train.stage_starts=[0.0]", "field.train.test_views=1", "field.train.eval_pts=[16]",
             "samplers=[MSERrand]", "modes=[pixel]", "n_pts=[16]", "n_poses=[10]", "seeds=[0]", "iterations=3",
             f"results.models={tmp_path / 'models'}",
             # fern's own train settings (a 128^3 grid) would outweigh the rest of the test: the same keys, small
             "datasets=[{name: lego, format: blender}, {name: fern, format: llff, image_size: [504, 378], "
             "options: {factor: 8}, train: {batch_rays: 1024, step_voxels: 1.0, resolutions: [32], stage_starts: [0.0]}}]"]
    args = ["orchestrator.launch", "experiments/real_data.yaml", "--data-root", str(data_root), "--no-aggregate",
            "--no-progress", "--no-mlflow", *(f"--set={s}" for s in small)]
    first = run(*args, "--results", str(tmp_path / "first"), timeout=600)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "fields stage: training lego, fern" in first.stdout and "trained 2 field(s)" in first.stdout
    assert "fields stage: lego trained: 10 steps" in first.stdout and "fields stage: fern trained: 10 steps" in first.stdout
    assert sorted(p.parent.name.split("-")[0] for p in (tmp_path / "models").glob("*/field.pt")) == ["fern", "lego"]
    trials = ResultStore(tmp_path / "first").trials()
    assert sorted(trials["dataset"]) == ["fern", "lego"] and (trials["status"] == "ok").all()
    for row in trials.itertuples():  # each trial records its field's test PSNRs, as its field.json has them
        recorded = json.loads(next((tmp_path / "models").glob(f"{row.dataset}-*/field.json")).read_text())["test_psnr"]
        assert json.loads(row.field_test_psnr) == recorded and "n_pts_16" in recorded

    plan = run(*args, "--results", str(tmp_path / "first"), "--dry-run")
    assert "field: grid, to train: none" in plan.stdout and "(2 trials already done)" in plan.stdout, plan.stdout
    fresh = run(*args, "--results", str(tmp_path / "second"), "--dry-run", "--set=field.train.steps=11")
    assert "to train: lego, fern" in fresh.stdout and "(0 trials already done)" in fresh.stdout


def launch_plan(tmp_path, results):
    from orchestrator.launch import parse_args
    from orchestrator.plan import make_plan

    args = parse_args([str(small_grid(tmp_path, str(results), samplers=["rand"], modes=["pixel"], n_poses=[10],
                                      seeds=[0])), "--no-mlflow", "--no-progress", "--no-aggregate"])
    return make_plan(args), args


def test_a_lock_or_grid_yaml_that_is_a_symlink_is_never_followed(tmp_path, capsys):
    from orchestrator.launch_run import run as run_launch
    from orchestrator.launch_run import trials_to_run

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    results = tmp_path / "results"
    results.mkdir()
    (results / "LOCK").symlink_to(victim)
    plan, args = launch_plan(tmp_path, results)
    assert run_launch(plan, args) == 7
    assert "symbolic link" in capsys.readouterr().err and victim.read_text() == "precious\n"
    (results / "LOCK").unlink()
    (results / "grid.yaml").symlink_to(victim)
    store = ResultStore(results)
    with store.lock("L"):
        trials_to_run(plan, args, store)
    assert victim.read_text() == "precious\n"
    assert not (results / "grid.yaml").is_symlink() and (results / "grid.yaml").read_text() == plan.grid_text


def test_a_lock_that_is_a_folder_an_unwritable_top_or_a_full_disk_exit_7_with_the_os_error(tmp_path, monkeypatch,
                                                                                           capsys):
    import errno

    from orchestrator import storage
    from orchestrator.launch_run import run as run_launch

    (tmp_path / "a" / "LOCK").mkdir(parents=True)
    plan, args = launch_plan(tmp_path, tmp_path / "a")
    assert run_launch(plan, args) == 7 and "Is a directory" in capsys.readouterr().err
    real_open, real_write = os.open, os.write

    def no_permission(path, *rest):
        if str(path).endswith("LOCK"):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, *rest)

    monkeypatch.setattr(storage.os, "open", no_permission)  # the top folder refuses new files; trials/ does not
    plan, args = launch_plan(tmp_path, tmp_path / "b")
    assert run_launch(plan, args) == 7 and "Permission denied" in capsys.readouterr().err
    monkeypatch.setattr(storage.os, "open", real_open)

    def disk_full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(storage.os, "write", disk_full)
    plan, args = launch_plan(tmp_path, tmp_path / "c")
    assert run_launch(plan, args) == 7 and "No space left on device" in capsys.readouterr().err
    monkeypatch.setattr(storage.os, "write", real_write)


def test_a_row_the_tables_cannot_hold_is_left_out_with_a_warning_and_the_rest_is_written(tmp_path, capsys):
    from dataclasses import replace

    from orchestrator.placement import Pending
    from orchestrator.recorder import Recorder

    store = ResultStore(tmp_path / "results")
    store.makedirs()
    specs = expand(load_grid(small_grid(tmp_path, str(tmp_path / "results"))))[:3]
    specs[1] = replace(specs[1], params={**specs[1].params, "seed": 2**64 - 1})  # no int64 holds it
    recorder = Recorder(store, None, "launch-1", "exact", 3, progress=False)
    for spec in specs:
        outcome = {"trial_id": spec.trial_id, "status": "ok", "error_message": None, "iterations": [],
                   "metrics": {"error_pct": 1.0, "forward_passes": 10}}
        recorder.add(spec, Pending(spec.trial_id, spec.field_key, spec.params, 1), outcome)
    recorder.close()
    assert sorted(store.trials()["trial_id"]) == sorted([specs[0].trial_id, specs[2].trial_id])
    assert f"trial {specs[1].trial_id} cannot be recorded (OverflowError" in capsys.readouterr().err


def test_results_in_memory_are_refused_at_start(tmp_path, capsys):
    from orchestrator.launch import main

    grid = small_grid(tmp_path, str(tmp_path / "results"))
    assert main([str(grid), "--results", "memory://bucket/tiny", "--no-mlflow"]) == 2
    assert "in the launch's own memory" in capsys.readouterr().err


def test_an_unreachable_head_fails_after_a_bounded_wait_with_a_message(tmp_path, capsys):
    from orchestrator.launch_run import run as run_launch

    plan, args = launch_plan(tmp_path, tmp_path / "results")
    args.address = "127.0.0.1:1"  # nothing listens there
    started = time.monotonic()
    assert run_launch(plan, args) == 1
    assert time.monotonic() - started < 30
    assert "cannot reach the Ray head at 127.0.0.1:1" in capsys.readouterr().err


def test_a_ray_that_does_not_start_gives_a_message_not_a_traceback(tmp_path, monkeypatch, capsys):
    import ray

    from orchestrator.launch_run import run as run_launch

    def timed_out(**options):
        raise Exception("Traceback line\nThe current node timed out during startup.")

    monkeypatch.setattr(ray, "init", timed_out)
    monkeypatch.setattr(ray._private.services, "resolve_ip_for_localhost", lambda ip: ip)  # as launch.main sets up
    plan, args = launch_plan(tmp_path, tmp_path / "results")
    assert run_launch(plan, args) == 1
    assert "error: Ray did not start: Exception: The current node timed out during startup." in capsys.readouterr().err


def test_a_local_ray_gets_a_session_folder_only_its_user_can_enter(monkeypatch):
    import stat

    import ray

    from orchestrator.cluster import start_ray

    seen = {}
    monkeypatch.setattr(ray, "init", lambda **options: seen.update(options))
    monkeypatch.setattr(ray._private.services, "resolve_ip_for_localhost", lambda ip: ip)  # as launch.main sets up
    start_ray(None)
    folder = seen["_temp_dir"]
    info = os.stat(folder)
    assert stat.S_IMODE(info.st_mode) == 0o700 and info.st_uid == os.getuid()
    assert len(folder) + len("/session_2026-12-18_14-16-29_123456_123456/sockets/plasma_store") < 107  # sun_path


@pytest.mark.slow
@pytest.mark.parametrize("signals", [(signal.SIGTERM,), (signal.SIGHUP,), (signal.SIGINT, signal.SIGINT)])
def test_a_stop_signal_stops_the_launch_like_ctrl_c(tmp_path, signals):
    from mlflow.tracking import MlflowClient

    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), seeds=[0, 1], iterations=12, n_pixels=[200], n_pts=[32],
                      resources={"num_cpus": 1, "trials_per_call": 1})
    log = tmp_path / "driver.log"
    driver = start("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress", "--workers", "1", log=log)
    try:
        wait_for(lambda: parquet_rows(results) >= 2, 240, "the first trials")
        for number in signals:
            os.kill(driver.pid, number)  # the driver alone, as a scheduler or a closed terminal does
            time.sleep(1.0)
        code = driver.wait(timeout=90)
    finally:
        stop_group(driver)
    text = log.read_text()
    assert code == 128 + signals[0], text
    assert "Traceback" not in text and "SIGTERM received" not in text and "PC: @" not in text, text
    written = parquet_rows(results)
    client = MlflowClient(f"sqlite:///{results / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("quickstart").experiment_id], max_results=1000)
    launches = [r for r in runs if r.data.tags.get("nerfloc.role") == "launch"]
    if len(signals) == 1:  # the buffer written, MLflow closed
        assert [r.info.status for r in launches] == ["KILLED"], text
        trials = [r for r in runs if r.data.tags.get("nerfloc.role") == "trial"]
        assert len(trials) == written and not [r for r in trials if r.info.status == "RUNNING"]
