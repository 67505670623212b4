"""The one record definition: every column of a trials and iterations row has a source that fills
it, the schemas are the Parquet files', and MLflow gets what the definition says."""

from __future__ import annotations

import dataclasses
import json

import pytest

from nerfloc_core.localise import IterationRecord, TrialConfig, TrialResult
from orchestrator import records
from orchestrator.grid import TrialSpec
from orchestrator.recorder import trial_rows
from orchestrator.runner import success
from orchestrator.storage import TABLES
from orchestrator.tracking import trial_payload


def a_result(params: dict) -> TrialResult:
    iteration = IterationRecord(**{f.name: 1 for f in dataclasses.fields(IterationRecord)})
    fields = {f.name: 2 for f in dataclasses.fields(TrialResult) if f.name not in ("config", "iterations")}
    return TrialResult(**fields, config=TrialConfig(**params), iterations=[iteration])


PARAMS = {"dataset": "procedural", "sampler": "ORB", "mode": "patch", "n_poses": 5, "n_pixels": 16, "n_pts": 8,
          "seed": 0, "iterations": 1, "sigma_e": 0.02}


def rows_of(params: dict) -> tuple[dict, list[dict]]:
    spec = TrialSpec("t1", None, "key", TrialConfig(**params), params)
    return trial_rows(spec, success("t1", a_result(params)) | {"worker": "n/1"}, 1, "launch", "grid")


def test_a_row_has_exactly_the_columns_of_the_schemas():
    row, iterations = rows_of(PARAMS)
    assert list(TABLES["trials"].names) == [c.name for c in records.TRIAL_COLUMNS] and set(row) == set(TABLES["trials"].names)
    assert set(iterations[0]) == set(TABLES["iterations"].names)


def test_params_columns_come_from_the_params_and_the_resampler_defaults_to_the_papers():
    row, _ = rows_of(PARAMS)
    assert row["sampler"] == "ORB" and row["resampler"] == "paper" and row["query_view"] == 2
    assert records.from_params(PARAMS | {"resampler": "mcl"})["resampler"] == "mcl"
    with pytest.raises(KeyError):
        records.from_params({k: v for k, v in PARAMS.items() if k != "sampler"})


def test_mlflow_gets_the_params_and_metrics_the_definition_names():
    row, iterations = rows_of(PARAMS)
    params, metrics, _ = trial_payload(row, iterations, "commit")
    logged = {p.key: p.value for p in params}
    assert logged == {k: str(v) for k, v in json.loads(row["params_json"]).items()} | {
        "field": "grid:key", "query_view": "2", "resampler": "paper"}  # an axis: stated where the params leave it out
    final = {m.key for m in metrics if not m.key.endswith("_by_iteration")}
    tracking_only = set(records.names(records.TRIAL_COLUMNS, source="track"))  # null in a localisation trial's row
    assert final == set(records.names(records.TRIAL_COLUMNS, mlflow="metric")) - tracking_only and "query_view" not in final
    steps = {m.key for m in metrics if m.key.endswith("_by_iteration")}
    assert steps == {f"{n}_by_iteration" for n in records.names(records.ITERATION_COLUMNS, mlflow="metric")}
