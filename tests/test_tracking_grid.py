"""Tracking grids: the ``sequence`` key checked and expanded (other grids keep their trial ids),
a tracking trial run by the worker's runner, its frames stored once per attempt, MLflow's step
metrics by frame (from a launch and from sync), the report's tracking tables, a launch end to end
that resumes, and the ``nerfloc`` command."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from datetime import datetime, timezone
from pathlib import Path

import pytest
import yaml

from orchestrator import records
from orchestrator.grid import GridError, canonical_hash, expand, field_key, load_grid
from orchestrator.recorder import frame_rows, trial_rows
from orchestrator.runner import TrackRunner
from orchestrator.storage import TABLES, ResultStore
from orchestrator_support import MODELS, REPO, run, trial_runs

QUICK = REPO / "experiments" / "tracking_quick.yaml"
GRIDS = sorted((REPO / "experiments").glob("*.yaml"))


def written(tmp_path: Path, **changes) -> Path:
    grid = yaml.safe_load(QUICK.read_text()) | changes
    path = tmp_path / "grid.yaml"
    path.write_text(yaml.safe_dump(grid))
    return path


@pytest.mark.parametrize(("change", "fault"), [
    ({"length": [1]}, r"sequence\.length\.0: Input should be greater than or equal to 2"),
    ({"length": 8}, r"sequence\.length: Input should be a valid list"),
    ({"motion_rotation_deg": [-1.0]}, r"sequence\.motion_rotation_deg\.0: Input should be greater than or equal to 0"),
    ({"motion_translation": [0.1, -0.5]}, r"sequence\.motion_translation\.1: Input should be greater than or equal to 0"),
    ({"kind": "spiral"}, r"sequence\.kind: Input should be 'path' or 'views'"),
    ({"kind": "views"}, r"sequence kind 'views' needs a dataset with photos"),
    ({"first_iterations": 0}, r"sequence\.first_iterations: Input should be greater than 0"),
    ({"length": [4, 4]}, r"sequence\.length: Value error, repeated values \['4'\]"),
    ({"frames": 4}, r"sequence\.frames: unknown key"),
])
def test_bad_sequence_settings_are_refused_naming_the_key(tmp_path, change, fault):
    grid = yaml.safe_load(QUICK.read_text())
    with pytest.raises(GridError, match=fault):
        load_grid(written(tmp_path, sequence=grid["sequence"] | change))


def test_a_datasets_sequence_needs_a_tracking_grid_and_iterations_must_be_positive(tmp_path):
    grid = {k: v for k, v in yaml.safe_load(QUICK.read_text()).items() if k != "sequence"}
    grid["datasets"][0]["sequence"] = {"length": [3]}
    path = tmp_path / "plain.yaml"
    path.write_text(yaml.safe_dump(grid))
    with pytest.raises(GridError, match=r"datasets \['procedural'\] have 'sequence' settings, but the grid has no"):
        load_grid(path)
    with pytest.raises(GridError, match="iterations: Value error, iterations must be at least 1, got 0"):
        load_grid(written(tmp_path, iterations=[3, 0]))


PLAIN = [p for p in GRIDS if not {"sequence", "variants"} & set(yaml.safe_load(p.read_text()))]
LARGE = {"full_grid", "reproduction", "replicates"}  # thousands of trials: seconds to load each


@pytest.mark.parametrize("path", [pytest.param(p, id=p.stem, marks=[pytest.mark.slow] if p.stem in LARGE else [])
                                  for p in PLAIN])
def test_a_grid_without_sequence_keeps_its_trial_ids_and_its_record(path):
    grid = load_grid(path)
    for trial in expand(grid):
        assert trial.sequence is None and trial.work == trial.params
        assert trial.trial_id == canonical_hash({"params": trial.params, "field": field_key(grid, trial.dataset)})
    dumped = grid.model_dump()
    assert "sequence" not in dumped and all("sequence" not in d for d in dumped["datasets"])


def test_the_sequence_axes_multiply_the_trials_and_every_setting_renames_a_trial(tmp_path):
    base = yaml.safe_load(QUICK.read_text())
    one = expand(load_grid(QUICK))
    assert len(one) == 2 * 2 and all(t.sequence["length"] == 3 for t in one)  # samplers x replicates
    assert one[0].frame_passes == [12 * 40 * 12 * 6, 12 * 40 * 12 * 3, 12 * 40 * 12 * 3]  # first_iterations 6
    assert one[0].forward_passes == sum(one[0].frame_passes) and one[0].work["sequence"] == one[0].sequence
    axes = base["sequence"] | {"length": [3, 5], "motion_rotation_deg": [1.0, 2.0, 4.0]}
    many = expand(load_grid(written(tmp_path, sequence=axes, iterations=[3, 6])))
    assert len(many) == len(one) * 2 * 3 * 2 and len({t.trial_id for t in many}) == len(many)
    slower = expand(load_grid(written(tmp_path, sequence=base["sequence"] | {"path_rotation_deg": 3.0})))
    assert not {t.trial_id for t in slower} & {t.trial_id for t in one}


def test_the_study_grids_reuse_the_replicates_grids_fields_and_hold_both_budgets():
    replicates = load_grid(REPO / "experiments" / "replicates.yaml")
    study = load_grid(REPO / "experiments" / "tracking.yaml")
    keys = {d.name: field_key(replicates, d) for d in replicates.datasets}
    assert {d.name: field_key(study, d) for d in study.datasets} == {n: keys[n] for n in ("lego", "fern")}
    budgets = {(t.params["n_poses"], t.params["n_pixels"], t.params["n_pts"], t.params["iterations"]) for t in expand(study)}
    assert {(45, 100, 16, 20), (10, 100, 16, 5)} <= budgets
    fern = [t for t in expand(study) if t.dataset.name == "fern"]
    assert {t.sequence["kind"] for t in fern} == {"views"} and {t.params["sampler"] for t in fern} == set(study.samplers)
    assert load_grid(REPO / "experiments" / "tracking_procedural.yaml").field.type == "procedural"


@pytest.fixture(scope="module")
def loaded():
    """The exact field and a small procedural scene in memory (24 px, 4 test views), as a worker holds them."""
    from nerfloc_core.datasets import procedural
    from nerfloc_core.scene import SceneDataset

    field, camera, poses = procedural.ProceduralField(), procedural.procedural_camera(24), procedural.camera_poses(100, 4)
    images = {"test": procedural.render_views(field, camera, poses["test"], n_pts=32)}
    names = {"test": [f"r_{i}" for i in range(4)], "train": [f"r_{i}" for i in range(100)]}
    return field, SceneDataset(name="procedural", kind="object", camera=camera, images=images, poses=poses,
                               names=names, source="procedural")


def test_a_tracking_trial_gives_its_summary_and_a_row_per_frame(loaded):
    trial = expand(load_grid(QUICK))[1]  # rand, replicate 1: a path from test view 1
    runner = TrackRunner()
    outcome = runner.run(loaded, [(trial.trial_id, trial.work)], "cpu")[0]
    assert outcome["status"] == "ok", outcome["error_message"]
    frames, metrics = outcome["frames"], outcome["metrics"]
    assert [f["frame"] for f in frames] == [0, 1, 2] and [f["iterations"] for f in frames] == [6, 3, 3]
    assert metrics["forward_passes"] == trial.forward_passes == sum(f["forward_passes"] for f in frames)
    assert metrics["forward_passes_per_frame"] == pytest.approx(trial.forward_passes / 3)
    assert metrics["error_pct"] == pytest.approx((frames[1]["error_pct"] + frames[2]["error_pct"]) / 2)
    assert metrics["frames_lost"] == sum(f["error_pct"] > 10.0 for f in frames[1:]) and metrics["query_view"] == 1
    assert len(json.loads(frames[0]["pose_json"])) == 4
    row, iterations = trial_rows(trial, outcome, 1, "launch", "exact")
    assert set(row) == set(TABLES["trials"].names) and not iterations
    assert row["sequence"] == "path" and row["sequence_length"] == 3 and row["first_iterations"] == 6
    assert row["replicate"] == 1 and row["frames_lost"] == metrics["frames_lost"]
    assert all(set(f) == set(TABLES["frames"].names) for f in frame_rows(row, outcome))
    again = runner.run(loaded, [(trial.trial_id, trial.work)], "cpu")[0]  # the path is rendered once
    assert len(runner.sequences) == 1 and again["frames"] == [{**f, "wall_seconds": g["wall_seconds"]}
                                                             for f, g in zip(frames, again["frames"])]


def test_a_sequence_longer_than_the_views_fails_its_trial_naming_why(loaded):
    trial = expand(load_grid(QUICK))[0]
    work = trial.work | {"sequence": trial.sequence | {"kind": "views", "length": 40}}
    outcome = TrackRunner().run(loaded, [("t", work)], "cpu")[0]
    assert outcome["status"] == "failed" and "views from the 0-th have 4 frames, not 40" in outcome["error_message"]


def attempt(trial_id: str, status: str = "ok") -> tuple[dict, list[dict]]:
    """A tracking trial's row and its 3 frames rows, as a launch writes them."""
    spec = expand(load_grid(QUICK))[0]
    row = {**records.from_params(spec.params, spec.sequence), "trial_id": trial_id, "status": status,
           "attempt_id": uuid.uuid4().hex, "finished_at": datetime.now(timezone.utc), "launch_id": "launch-1",
           "params_json": json.dumps(spec.params), "field": "exact:x", "error_pct": 2.0, "wall_seconds": 0.3,
           "forward_passes": 100, "frames_lost": 0, "forward_passes_per_frame": 33.3, "error_message": None}
    frames = [{"trial_id": trial_id, "attempt_id": row["attempt_id"], "frame": k, "name": f"path_{k:03d}",
               "error_pct": 1.0 + k, "translation_error_pct": 0.5, "rotation_error_pct": 0.5, "rotation_error_deg": 0.9,
               "forward_passes": 30 + k, "iterations": 3, "wall_seconds": 0.1, "pose_json": "[]"} for k in range(3)]
    return row, frames


def test_frames_are_read_for_the_kept_attempt_only_and_a_cut_short_write_is_set_aside(tmp_path):
    store = ResultStore(tmp_path)
    store.makedirs()
    failed, retried, other = attempt("t1", "failed"), attempt("t1"), attempt("t2")
    store.write([failed[0], other[0]], [], failed[1] + other[1])
    store.write([retried[0]], [], retried[1])
    assert len(store.read("frames")) == 9 and len(store.frames()) == 6  # the failed attempt's frames left out
    assert set(store.frames()["attempt_id"]) == {retried[0]["attempt_id"], other[0]["attempt_id"]}
    cut = attempt("t3")  # a write cut short: its frames part, no trials part
    store._write_table("frames", "part-cut.parquet", cut[1])
    assert len(store.read("frames")) == 12 and len(store.frames()) == 6
    assert [line.split(": ")[-1] for line in store.quarantine()] == ["no trials part of the same name (a write cut short)"]
    assert (tmp_path / "quarantine" / "frames" / "part-cut.parquet").is_file() and len(store.read("frames")) == 9
    assert store.finished_ids(retry_failed=True) == {"t1", "t2"}


def test_a_tracking_trials_run_has_each_frame_as_a_step():
    from orchestrator.tracking import run_name, trial_params, trial_payload

    row, frames = attempt("t1")
    params, metrics, _ = trial_payload(row, [], "commit", frames)
    by_frame = [(m.key, m.step, m.value) for m in metrics if m.key.endswith("_by_frame")]
    assert {key for key, _, _ in by_frame} == {f"{n}_by_frame" for n in records.names(records.FRAME_COLUMNS, mlflow="metric")}
    assert [(step, value) for key, step, value in by_frame if key == "error_pct_by_frame"] == [(0, 1.0), (1, 2.0), (2, 3.0)]
    assert {m.key for m in metrics} >= {"frames_lost", "forward_passes_per_frame", "error_pct"}
    assert {p.key: p.value for p in params}["motion_rotation_deg"] == "2.0"
    assert run_name(trial_params(row)).endswith(" r0 path x3")


@pytest.mark.slow
def test_sync_rebuilds_a_tracking_trials_steps_from_parquet(tmp_path):
    from orchestrator.tracking import MlflowLog, sync

    row, frames = attempt("t1")
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    store.write([row], [], frames)
    log = MlflowLog(f"sqlite:///{tmp_path / 'mlflow.db'}", "tracking", store.canonical)
    assert sync(store, log)["logged"] == 1
    run_id = log.trial_runs()[0].info.run_id
    history = log.client.get_metric_history(run_id, "forward_passes_by_frame")
    assert sorted((m.step, m.value) for m in history) == [(0, 30.0), (1, 31.0), (2, 32.0)]
    assert log.client.get_run(run_id).data.params["sequence_length"] == "3"


def test_the_report_has_the_tracking_tables_and_none_of_the_papers(tmp_path):
    from orchestrator.aggregate import build_report
    from orchestrator.report.results import read_results

    store = ResultStore(tmp_path)
    store.makedirs()
    rows = [attempt(f"t{i}") for i in range(2)]
    rows[1][1][2]["error_pct"] = 40.0  # one later frame lost
    store.write([r for r, _ in rows], [], [f for _, fs in rows for f in fs])
    report = build_report(read_results(tmp_path))
    assert [t.name for t in report.tables] == ["tracking", "tracking_by_frame"]
    data = report.tables[0].data.iloc[0]
    assert (data["n_sequences"], data["frames_after_first"], data["frames_lost"]) == (2, 4, 1)
    assert data["mean_error_pct_after_first"] == pytest.approx((2 + 3 + 2 + 40) / 4)
    assert data["forward_passes_per_frame"] == pytest.approx(31.0)
    assert list(report.tables[1].data.columns[-3:]) == ["frame_0", "frame_1", "frame_2"]
    assert not any("No trial has finished yet" in note for note in report.notes)


@pytest.mark.slow
def test_tracking_quick_end_to_end_then_a_relaunch_runs_nothing(tmp_path):
    results = tmp_path / "results"
    trials = expand(load_grid(QUICK))
    out = run("orchestrator.launch", str(QUICK), "--no-mlflow", "--no-progress", "--results", str(results),
              "--models", MODELS)
    assert out.returncode == 0, out.stdout + out.stderr
    store = ResultStore(results)
    assert len(store.read("trials")) == len(trials) and (store.trials()["status"] == "ok").all()
    assert len(store.read("frames")) == len(store.frames()) == len(trials) * 3
    assert len(store.read("iterations")) == 0
    table = (results / "report" / "tables" / "tracking.csv").read_text()
    assert "rand" in table and "MSERrand" in table
    again = run("orchestrator.launch", str(QUICK), "--no-mlflow", "--no-progress", "--no-aggregate",
                "--results", str(results), "--models", MODELS)
    assert again.returncode == 0 and f"{len(trials)} already done or skipped, 0 to run" in again.stdout
    assert len(store.read("trials")) == len(trials) and len(store.read("frames")) == len(trials) * 3


@pytest.mark.slow
def test_a_tracking_launch_logs_each_frame_to_mlflow(tmp_path):
    results = tmp_path / "results"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    out = run("orchestrator.launch", str(QUICK), "--no-progress", "--no-aggregate", "--results", str(results),
              "--models", MODELS, env={"MLFLOW_TRACKING_URI": uri})
    assert out.returncode == 0, out.stdout + out.stderr
    runs = trial_runs(uri, "tracking_quick")
    assert len(runs) == len(expand(load_grid(QUICK)))
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    for key in ("error_pct_by_frame", "translation_error_pct_by_frame", "rotation_error_pct_by_frame",
                "forward_passes_by_frame"):
        assert sorted(m.step for m in client.get_metric_history(runs[0].info.run_id, key)) == [0, 1, 2], key
    assert runs[0].data.params["sequence"] == "path" and "frames_lost" in runs[0].data.metrics


def test_the_nerfloc_command_lists_its_commands_and_runs_track(capsys, tmp_path):
    from orchestrator.cli import COMMANDS, main

    with pytest.raises(SystemExit) as done:
        main(["--help"])
    listed = capsys.readouterr().out
    assert done.value.code == 0 and all(name in listed for name in COMMANDS)
    with pytest.raises(SystemExit) as listed:
        main(["localise", "--help"])  # the command's own flags
    assert listed.value.code == 0 and "--sampler" in capsys.readouterr().out
    with pytest.raises(SystemExit) as bad:
        main(["trak"])
    assert bad.value.code == 2 and "invalid choice: 'trak'" in capsys.readouterr().err
    out = tmp_path / "track.json"
    assert main(["track", "--dataset", "procedural", "--field", "procedural", "--resolution", "24", "--frames", "2",
                 "--poses", "6", "--pixels", "20", "--pts", "8", "--iterations", "2", "--json", str(out)]) == 0
    assert len(json.loads(out.read_text())["frames"]) == 2 and "after the first frame" in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:
        main(["track", "--dataset", "procedural", "--field", "procedural", "--frames", "1"])
    assert "at least 2 frames" in str(refused.value.code)


def test_python_m_orchestrator_cli_is_the_same_command():
    out = subprocess.run([sys.executable, "-m", "orchestrator.cli", "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and "track" in out.stdout and "localise" in out.stdout
