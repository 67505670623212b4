"""MLflow: runs land on an mlflow server; the grid outlives the server; sync_mlflow fills exactly."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import threading
import time
import urllib.request
import uuid
from pathlib import Path

import pytest

from orchestrator.grid import GridError, expand, load_grid
from orchestrator.recorder import trial_rows
from orchestrator.storage import ResultStore, utc_now
from orchestrator.runner import failure
from orchestrator.tracking import (BackgroundTracker, MlflowLog, chart_url, literal, log_report, resolve_tracking_uri,
                                   run_name, sqlite_uri, sync)
from orchestrator_support import parquet_rows, run, small_grid, start, stop_group, trial_runs, wait_for


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mlflow_server(folder: Path, log: Path):
    """An mlflow server on 127.0.0.1 (one worker, no job runner) over a sqlite store in ``folder``."""
    port = free_port()
    server = start("mlflow", "server", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
                   "--backend-store-uri", f"sqlite:///{folder / 'server.db'}",
                   "--default-artifact-root", str(folder / "artifacts"), log=log,
                   env={"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"})
    uri = f"http://127.0.0.1:{port}"

    def healthy():
        try:
            return urllib.request.urlopen(f"{uri}/health", timeout=2).status == 200
        except OSError:
            return False

    try:
        wait_for(healthy, 120, "the mlflow server")
    except TimeoutError:
        stop_group(server)
        raise
    return server, uri


@pytest.mark.slow
def test_grid_completes_when_the_server_stops_and_sync_fills_mlflow_exactly(tmp_path):
    results = tmp_path / "results"
    grid = small_grid(tmp_path, str(results), resources={"num_cpus": 1, "trials_per_call": 1})
    ids = sorted(t.trial_id for t in expand(load_grid(grid)))
    server, uri = mlflow_server(tmp_path, tmp_path / "server.log")
    try:
        driver = start("orchestrator.launch", str(grid), "--no-aggregate", "--no-progress",
                       log=tmp_path / "driver.log", env={"MLFLOW_TRACKING_URI": uri})
        try:
            wait_for(lambda: len(trial_runs(uri, "quickstart")) >= 3, 240, "runs on the server")
        finally:
            stop_group(server)  # mid-grid
        driver.wait(300)
    finally:
        stop_group(driver)
    output = (tmp_path / "driver.log").read_text()
    assert driver.returncode == 0, output
    assert "MLflow logging stopped" in output and "incomplete" in output
    assert parquet_rows(results) == len(ids)

    server, uri = mlflow_server(tmp_path, tmp_path / "server2.log")  # the same store, back up
    try:
        before = trial_runs(uri, "quickstart")  # complete ones, and maybe one the stop cut short
        logged_before = sum(r.data.tags.get("nerfloc.complete") == "true" for r in before)
        assert logged_before < len(ids)
        out = run("orchestrator.sync_mlflow", str(results), "--tracking-uri", uri)
        assert out.returncode == 0, out.stdout + out.stderr
        assert f"{len(ids)} trials, {logged_before} already logged, {len(ids) - logged_before} logged now, " \
               f"{len(before) - logged_before} stale runs deleted" in out.stdout, out.stdout
        runs = trial_runs(uri, "quickstart")
        assert sorted(r.data.tags["nerfloc.trial_id"] for r in runs) == ids
        store = ResultStore(results)
        assert sync(store, MlflowLog(uri, "quickstart", store.canonical))["logged"] == 0  # idempotent
    finally:
        stop_group(server)


def attempt(trial_id: str, status: str, launch_id: str = "launch-1") -> dict:
    return {"trial_id": trial_id, "status": status, "attempt_id": uuid.uuid4().hex, "finished_at": utc_now(),
            "dataset": "procedural", "sampler": "rand", "mode": "pixel", "n_poses": 5, "n_pixels": 10,
            "n_pts": 8, "seed": 0, "error_pct": 1.5 if status == "ok" else None, "field": "exact:x",
            **({"query_view": 0} if status == "ok" else {}), "error_message": None if status == "ok" else "boom", "launch_id": launch_id,
            "params_json": '{"dataset": "procedural", "mode": "pixel", "n_pixels": 10, "n_poses": 5, '
                           '"n_pts": 8, "sampler": "rand", "seed": 0}'}


def test_sync_replaces_superseded_and_incomplete_runs_and_logs_missing_ones(tmp_path):
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    failed, retried, lone = attempt("t1", "failed"), attempt("t1", "ok", "launch-2"), attempt("t2", "ok")
    store.write([failed, lone], [{"trial_id": "t2", "iteration": 1, "error_pct": 3.0, "attempt_id": lone["attempt_id"]}])
    log = MlflowLog(f"sqlite:///{tmp_path / 'mlflow.db'}", "grid", store.canonical)
    parent = log.parent_run("launch-1", "grid", 2)
    log.log_trial(parent, failed, [])  # the failed attempt, logged by the first launch
    half = log.client.create_run(log.experiment_id, tags={"nerfloc.role": "trial", "nerfloc.results": store.canonical})
    store.write([retried], [])  # the retry, never logged; `half` is a run an interruption left behind

    assert sync(store, log) == {"trials": 2, "already_logged": 0, "logged": 2, "deleted": 2}
    runs = {r.data.tags["nerfloc.trial_id"]: r for r in log.trial_runs()}
    assert sorted(runs) == ["t1", "t2"] and half.info.run_id not in {r.info.run_id for r in runs.values()}
    assert runs["t1"].data.tags["nerfloc.attempt_id"] == retried["attempt_id"]
    assert runs["t1"].data.tags["mlflow.parentRunId"] != runs["t2"].data.tags["mlflow.parentRunId"]  # its launch
    assert [m.value for m in log.client.get_metric_history(runs["t2"].info.run_id, "error_pct_by_iteration")] == [3.0]
    assert sync(store, log) == {"trials": 2, "already_logged": 2, "logged": 0, "deleted": 0}


def test_sync_of_results_whose_grid_is_an_alias_bomb_is_a_message(tmp_path):
    (tmp_path / "results").mkdir()
    lines = ["name: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 7)]
    (tmp_path / "results" / "grid.yaml").write_text("\n".join(lines) + "\n")
    out = run("orchestrator.sync_mlflow", str(tmp_path / "results"), timeout=60)
    assert out.returncode == 2 and "expands to more than 100,000 YAML nodes" in out.stderr, out.stderr


@pytest.mark.parametrize(("text", "fault"), [("", "not a launched grid"), ("name: g\nmlflow: null\n", None),
                                             ("name: g\nmlflow: [1]\n", "'mlflow' must be a mapping"),
                                             ("- a list\n", "not a launched grid")])
def test_sync_of_a_grid_yaml_that_is_empty_or_odd_is_a_message(tmp_path, text, fault):
    from orchestrator.storage import ResultStore
    from orchestrator.sync_mlflow import grid_settings

    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "grid.yaml").write_text(text)
    store = ResultStore(str(tmp_path / "results"))
    if fault is None:
        assert grid_settings(store) == {"name": "g"}  # mlflow: null is no settings
    else:
        with pytest.raises(GridError, match=fault):
            grid_settings(store)


def test_a_failed_trial_is_logged_as_a_failed_run_and_logging_goes_on(tmp_path):
    """Rows as the launch makes them: a failed outcome has no metrics (no query_view)."""
    specs = expand(load_grid(small_grid(tmp_path, str(tmp_path / "results"))))[:2]
    try:
        raise ValueError("query_view 99 is not a test view")
    except ValueError as error:
        failed = failure(specs[0].trial_id, error)
    ok = {"trial_id": specs[1].trial_id, "status": "ok", "error_message": None, "iterations": [],
          "metrics": {"query_view": 3, "error_pct": 1.5, "forward_passes": 100}}
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = BackgroundTracker(lambda: MlflowLog(uri, "quickstart", "results"), "launch-1", "quickstart", 2)
    for spec, outcome in [(specs[0], failed), (specs[1], ok)]:
        tracker.log(*trial_rows(spec, outcome, 1, "launch-1", "exact"))
    tracker.close(timeout=60)
    assert tracker.error is None and tracker.logged == 2
    runs = {r.data.tags["nerfloc.trial_id"]: r for r in trial_runs(uri, "quickstart")}
    assert runs[specs[0].trial_id].info.status == "FAILED" and "query_view" not in runs[specs[0].trial_id].data.params
    assert "query_view 99" in runs[specs[0].trial_id].data.tags["nerfloc.error_message"]
    assert runs[specs[1].trial_id].info.status == "FINISHED" and runs[specs[1].trial_id].data.params["query_view"] == "3"


def test_mlflow_gets_a_trial_only_once_its_parquet_part_is_written(tmp_path):
    from orchestrator.recorder import Recorder
    from orchestrator.placement import Pending

    events = []

    class Store:
        def write(self, trials, iterations, frames=()):
            events.append(("parquet", [t["trial_id"] for t in trials]))

    class Tracker:
        def log(self, row, iterations, frames=()):
            events.append(("mlflow", row["trial_id"]))

    specs = expand(load_grid(small_grid(tmp_path, str(tmp_path / "results"))))[:2]
    recorder = Recorder(Store(), Tracker(), "launch-1", "exact", len(specs), progress=False)
    for spec in specs:
        outcome = {"trial_id": spec.trial_id, "status": "ok", "error_message": None, "iterations": [],
                   "metrics": {"query_view": 0, "error_pct": 1.0, "forward_passes": 10}}
        recorder.add(spec, Pending(spec.trial_id, spec.field_key, spec.params, 1), outcome)
    assert events == []  # buffered: neither is in Parquet yet
    recorder.close()
    assert events == [("parquet", [s.trial_id for s in specs])] + [("mlflow", s.trial_id) for s in specs]


def test_a_launch_or_sync_closes_the_runs_a_killed_launch_left_running(tmp_path):
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    killed = MlflowLog(uri, "grid", store.canonical)
    parent = killed.parent_run("launch-1", "grid", 2)
    child = killed.client.create_run(killed.experiment_id, tags={"nerfloc.role": "trial",
                                                                 "nerfloc.results": store.canonical})
    other = MlflowLog(uri, "grid", "elsewhere").parent_run("launch-0", "grid", 1)  # another results location

    tracker = BackgroundTracker(lambda: MlflowLog(uri, "grid", store.canonical), "launch-2", "grid", 0)
    tracker.close(timeout=60)
    status = {r.info.run_id: r.info.status for r in killed.client.search_runs([killed.experiment_id])}
    assert status[parent] == "FAILED" and status[child.info.run_id] == "FAILED" and status[other] == "RUNNING"
    assert sorted(status.values()).count("FINISHED") == 1  # the relaunch's own parent

    again = killed.parent_run("launch-3", "grid", 0)  # killed too; then sync
    sync(store, killed)
    assert killed.client.get_run(again).info.status == "FAILED"


def logged_trials(tmp_path, n: int = 3) -> tuple[MlflowLog, str, list[dict]]:
    """An experiment with a launch run and ``n`` trial runs of 12.5 s each (ORB first: it takes a sampler setting)."""
    log = MlflowLog(sqlite_uri(tmp_path / "mlflow.db"), "quickstart", "results")
    parent = log.parent_run("20261218T000000-abcdef", "quickstart", n)
    rows = []
    for i in range(n):
        row = attempt(f"t{i}", "ok") | {"wall_seconds": 12.5, "forward_passes": 1000 + i, "points_evaluated": 900,
                                         "sampler": "ORB" if i == 0 else "rand", "resampler": None}
        params = {"dataset": "procedural", "mode": "pixel", "n_pixels": 10, "n_poses": 5, "n_pts": 8,
                  "sampler": row["sampler"], "seed": i, **({"orb_detector": "strongest"} if i == 0 else {})}
        row["params_json"] = json.dumps(params, sort_keys=True)
        log.log_trial(parent, row, [])
        rows.append(row)
    return log, parent, rows


@pytest.mark.slow  # an MLflow sqlite store takes 10-30 s to create on a loaded 2-core machine
def test_a_trial_run_has_its_own_times_the_grid_axes_and_its_results(tmp_path):
    log, _, rows = logged_trials(tmp_path)
    runs = {r.data.tags["nerfloc.trial_id"]: r for r in log.trial_runs()}
    for row in rows:
        run = runs[row["trial_id"]]
        end = int(row["finished_at"].timestamp() * 1000)
        assert (run.info.start_time, run.info.end_time) == (end - 12500, end)
        assert set(run.data.params) >= {"dataset", "sampler", "mode", "n_poses", "n_pixels", "n_pts", "seed",
                                        "resampler", "field"}
        assert ("orb_detector" in run.data.params) == (row["sampler"] == "ORB")
        assert "unknown" not in run.data.params.values() and run.data.params["resampler"] == "paper"
        assert run.data.metrics["wall_seconds"] == 12.5 and run.data.metrics["points_evaluated"] == 900
        assert run.data.metrics["forward_passes"] == row["forward_passes"] and run.data.metrics["error_pct"] == 1.5
    assert runs["t1"].info.run_name == "procedural rand pixel 5p 10px 8pts s1"


def test_run_names_add_the_resampler_and_replicate_where_there_are_some():
    params = {"dataset": "lego", "sampler": "MSERrand", "mode": "pixel", "n_poses": 45, "n_pixels": 100, "n_pts": 16,
              "seed": 0}
    assert run_name(params) == "lego MSERrand pixel 45p 100px 16pts s0"
    assert run_name(params | {"resampler": "mcl", "replicate": 2}) == "lego MSERrand pixel 45p 100px 16pts s0 mcl r2"


@pytest.mark.slow  # an MLflow sqlite store takes 10-30 s to create on a loaded 2-core machine
def test_the_report_goes_to_the_latest_launch_run_with_a_metric_per_cell(tmp_path):
    log, parent, _ = logged_trials(tmp_path, 1)
    report = tmp_path / "report"
    (report / "tables").mkdir(parents=True)
    (report / "figures").mkdir()
    (report / "index.html").write_text("<html></html>")
    (report / "tables" / "mean_error.csv").write_text(
        "mode,sampler,dataset,mean_error_pct,n_trials,ci95_low_pct,ci95_high_pct\n"
        "pixel,rand,procedural,21.8,4,10.5,33.0\npatch,MSER,procedural,5.0,4,,\n")
    (report / "tables" / "mean_error.md").write_text("| a |\n")
    (report / "figures" / "curves.png").write_bytes(b"\x89PNG")
    (report / "figures" / "curves.svg").write_text("<svg/>")
    assert log_report(log, report, "name: quickstart\n") == parent
    run = log.client.get_run(parent)
    assert run.data.metrics == {"procedural/pixel/rand/mean_error_pct": 21.8, "procedural/pixel/rand/ci95_low_pct": 10.5,
                                "procedural/pixel/rand/ci95_high_pct": 33.0, "procedural/patch/MSER/mean_error_pct": 5.0}
    files = {f.path for f in log.client.list_artifacts(parent)} | \
        {f.path for d in ("report", "report/tables", "report/figures") for f in log.client.list_artifacts(parent, d)}
    assert {"grid.yaml", "report/index.html", "report/tables/mean_error.csv", "report/tables/mean_error.md",
            "report/figures/curves.png"} <= files and "report/figures/curves.svg" not in files


@pytest.mark.slow
def test_the_printed_urls_open_on_the_trial_runs_grouped_by_sampler_and_their_chart_in_the_mlflow_ui(tmp_path):
    """MLflow 3.18's UI ignores mlflow.experimentKind (a fresh browser gets the GenAI "Send your first
    trace" page): the URLs the launch prints pick the workflow and a shared view of the trial runs,
    grouped by sampler (a row per sampler with its runs' averages), and its chart of error_pct
    against n_poses with a colour per sampler."""
    log, _, rows = logged_trials(tmp_path)
    if shutil.which("chromium") is None:
        pytest.fail("chromium not installed: run `bash scripts/system-packages.sh`")
    port = free_port()
    server = start("mlflow", "ui", "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
                   "--backend-store-uri", log.tracking_uri, log=tmp_path / "ui.log",
                   env={"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"})
    try:
        wait_for(lambda: healthy(f"http://127.0.0.1:{port}"), 120, "mlflow ui")
        url = log.runs_url().replace("127.0.0.1:5000", f"127.0.0.1:{port}")
        text = page_text(url, tmp_path / "profile")
        chart = page_text(chart_url(url), tmp_path / "profile3", 60000)
        bare = page_text(f"http://127.0.0.1:{port}/#/experiments/{log.experiment_id}", tmp_path / "profile2")
    finally:
        stop_group(server)
    assert "Send your first trace" in bare  # what the experiment's own link shows a fresh browser
    assert "Send your first trace" not in text and "3 matching runs" in text, text[:2000]
    for row in rows:
        assert f"procedural {row['sampler']} pixel 5p 10px 8pts s{row['params_json'][-2]}" in text, text[:2000]
    assert "12.5s" in text and "error_pct" in text and "sampler" in text  # the trial's duration, columns
    assert "Group by: sampler" in text and "Group: ORB 1" in text and "Group: rand 2" in text, text[:2000]
    assert "1.5 (average)" in text  # a group's row: its runs' mean error_pct
    assert "n_poses vs. error_pct" in chart and re.search(r"n_poses error_pct (rand ORB|ORB rand)", chart), chart[:2000]


def healthy(uri: str) -> bool:
    try:
        return urllib.request.urlopen(f"{uri}/health", timeout=2).status == 200
    except OSError:
        return False


def page_text(url: str, profile: Path, budget_ms: int = 30000) -> str:
    """The visible text of ``url`` in headless Chromium after ``budget_ms`` of virtual time (killed after 120 s)."""
    process = subprocess.Popen(["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                "--disable-background-networking", f"--user-data-dir={profile}",
                                f"--virtual-time-budget={budget_ms}", "--window-size=1400,1000", "--dump-dom", url],
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        dom, _ = process.communicate(timeout=120)
    finally:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        process.wait()
    dom = re.sub(r"<(script|style)[^>]*>.*?</\1>", "", dom, flags=re.S)
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", " ", dom)))


@pytest.mark.slow  # an MLflow sqlite store takes 10-30 s to create on a loaded 2-core machine
def test_a_results_path_with_an_apostrophe_is_logged_and_synced(tmp_path):
    """D10: the path once went into the filter string, which then failed to parse."""
    store = ResultStore(tmp_path / "it's results")
    store.makedirs()
    row = attempt("t1", "ok")
    store.write([row], [])
    log = MlflowLog(resolve_tracking_uri(store), "grid", store.canonical)
    assert sync(store, log) == {"trials": 1, "already_logged": 0, "logged": 1, "deleted": 0}
    assert sync(store, log)["already_logged"] == 1
    assert (tmp_path / "it's results" / "mlflow.db").is_file()


@pytest.mark.slow  # an MLflow sqlite store takes 10-30 s to create on a loaded 2-core machine
def test_a_crafted_results_path_cannot_touch_another_locations_runs(tmp_path):
    """D11: a directory name that closes the quote and adds a clause once made sync delete every
    run of the other location sharing the tracking store."""
    uri = sqlite_uri(tmp_path / "shared.db")
    victim = ResultStore(tmp_path / "r_kill")
    victim.makedirs()
    rows = [attempt(f"t{i}", "ok") for i in range(3)]
    victim.write(rows, [])
    assert sync(victim, MlflowLog(uri, "grid", victim.canonical))["logged"] == 3
    evil = ResultStore(tmp_path / "r_kill' and tags.`nerfloc.results` != 'q")
    evil.makedirs()
    evil.write([attempt("t9", "ok")], [])
    assert sync(evil, MlflowLog(uri, "grid", evil.canonical)) == {
        "trials": 1, "already_logged": 0, "logged": 1, "deleted": 0}
    assert len(MlflowLog(uri, "grid", victim.canonical).trial_runs()) == 3
    with pytest.raises(ValueError, match="filter string"):
        literal("x' or '1' = '1")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["r%41b", "r?x=1", "r#frag"])
def test_the_default_sqlite_store_lies_inside_the_results_whatever_their_name(tmp_path, name):
    """D12: SQLAlchemy decodes %xx and cuts at ? and #: the path is percent-encoded."""
    store = ResultStore(tmp_path / name)
    store.makedirs()
    MlflowLog(resolve_tracking_uri(store), "grid", store.canonical)
    assert (tmp_path / name / "mlflow.db").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


@pytest.mark.slow  # an MLflow sqlite store takes 10-30 s to create on a loaded 2-core machine
def test_sync_keeps_the_runs_of_trials_whose_part_does_not_read_and_says_so(tmp_path, capsys):
    """D37: the runs of trials in an unreadable part were deleted without a word."""
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    store.write([attempt("t1", "ok")], [])
    store.write([attempt("t2", "ok")], [])
    log = MlflowLog(sqlite_uri(tmp_path / "mlflow.db"), "grid", store.canonical)
    assert sync(store, log)["logged"] == 2
    part = sorted((tmp_path / "results" / "trials").glob("*.parquet"))[0]
    part.write_bytes(part.read_bytes()[:100])
    store = ResultStore(tmp_path / "results")
    assert sync(store, log) == {"trials": 1, "already_logged": 1, "logged": 0, "deleted": 0}
    assert len(log.trial_runs()) == 2
    assert "did not read" in capsys.readouterr().err


def test_ctrl_c_does_not_wait_for_a_slow_tracking_server(tmp_path):
    """D21: stop() waited up to 60 s for the tracker after Ctrl-C."""
    import ray  # noqa: F401 - imported by a launch long before it stops

    from orchestrator.launch_run import stop

    class Slow:  # a tracking server answering in 2 s per request
        def __getattr__(self, name):
            return lambda *args, **kwargs: time.sleep(2) or "run"

    tracker = BackgroundTracker(Slow, "launch-1", "grid", 10)
    for i in range(10):
        tracker.log({"trial_id": f"t{i}"}, [])
    started = time.monotonic()
    stop(None, tracker, "KILLED")
    assert time.monotonic() - started < 8 and tracker.error == "still logging after 3 s"


@pytest.mark.slow  # a Python process importing MLflow: 15-40 s here
def test_sync_gives_up_on_a_trickling_server_after_its_timeout(tmp_path):
    """D22: a server that sends a byte every second never trips a request's timeout."""
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    store.write_text("grid.yaml", "name: grid\n")
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    stopped = threading.Event()

    def trickle():
        listener.settimeout(1)
        while not stopped.is_set():
            try:
                connection, _ = listener.accept()
            except OSError:
                continue
            connection.sendall(b"HTTP/1.1 200 OK\r\n")
            while not stopped.wait(1):
                try:
                    connection.sendall(b"X")
                except OSError:
                    break
            connection.close()

    thread = threading.Thread(target=trickle, daemon=True)
    thread.start()
    try:
        started = time.monotonic()
        out = run("orchestrator.sync_mlflow", str(tmp_path / "results"), "--timeout", "4", "--tracking-uri",
                  f"http://127.0.0.1:{listener.getsockname()[1]}", timeout=120)
    finally:
        stopped.set()
        thread.join(5)
        listener.close()
    assert out.returncode == 5 and "not done after 4 s" in out.stderr, out.stderr
    assert time.monotonic() - started < 60


@pytest.mark.slow  # an MLflow sqlite store takes 10-30 s to create on a loaded 2-core machine
def test_a_relaunch_after_a_kill_logs_the_trial_being_logged_and_drops_its_partial_run(tmp_path):
    """D38: a SIGKILL in log_trial left a tagless RUNNING run and the trial missing from MLflow;
    the relaunch closed the run as FAILED and said "all logged"."""
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    done, cut = attempt("t1", "ok"), attempt("t2", "ok")
    store.write([done, cut], [])
    uri = sqlite_uri(tmp_path / "mlflow.db")
    killed = MlflowLog(uri, "grid", store.canonical)
    parent = killed.parent_run("launch-1", "grid", 2)
    killed.log_trial(parent, done, [])
    partial = killed.client.create_run(killed.experiment_id, tags={
        "mlflow.parentRunId": parent, "nerfloc.role": "trial", **killed.location_tags()})  # the kill came here
    mine = attempt("t3", "ok", "launch-2")  # the relaunch's own trial, flushed before its tracker repairs
    store.write([mine], [])

    tracker = BackgroundTracker(lambda: MlflowLog(uri, "grid", store.canonical), "launch-2", "grid", 1, store)
    tracker.log(mine, [])
    tracker.close(timeout=120)
    assert tracker.error is None and tracker.repaired == {"trials": 2, "already_logged": 1, "logged": 1, "deleted": 1}
    runs = killed.trial_runs()
    assert sorted(r.data.tags["nerfloc.trial_id"] for r in runs) == ["t1", "t2", "t3"]
    assert partial.info.run_id not in {r.info.run_id for r in runs}


@pytest.mark.slow  # an MLflow sqlite store takes 10-30 s to create on a loaded 2-core machine
def test_a_long_sync_says_how_far_it_is(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("orchestrator.tracking.PROGRESS_SECONDS", 0.0)
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    store.write([attempt(f"t{i}", "ok") for i in range(3)], [])
    sync(store, MlflowLog(sqlite_uri(tmp_path / "mlflow.db"), "grid", store.canonical))
    assert "MLflow sync: 2 of 3 trial runs logged" in capsys.readouterr().out  # an info line


def test_without_a_progress_bar_the_trials_get_a_line_every_25_s(tmp_path, monkeypatch, capsys):
    from orchestrator import recorder

    class Store:
        def write(self, trials, iterations):
            pass

    clock = [0.0]
    monkeypatch.setattr(recorder.time, "monotonic", lambda: clock[0])
    board = recorder.Recorder(Store(), None, "launch-1", "exact", 48, progress=False)
    clock[0] = 20.0
    board.tick()
    assert capsys.readouterr().out == ""
    clock[0] = 26.0
    board.tick()
    assert capsys.readouterr().out.startswith("trials: 0 of 48 done (0 failed) in 26 s")
