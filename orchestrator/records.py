"""The one definition of a trial's records: the trials row and the iterations rows.

Each column has a name, an Arrow type (the Parquet schema, ``storage.TABLES``), a source and what
MLflow makes of it:

- source ``params``: the trial's TrialConfig setting of that name (``TrialSpec.params``; ``default``
  where the params may lack it, e.g. rows of trials launched before the setting existed);
  ``result``: the attribute of that name of the worker's ``TrialResult`` (trials) or of each of
  its iterations (iterations), which ``runner.success`` returns; ``launch``: what the driver
  adds (ids, status, field, times; ``recorder.trial_rows``).
- mlflow ``param`` / ``metric`` (``tracking.trial_payload``; iterations' metrics are logged by
  iteration as ``<name>_by_iteration``), or None. Every TrialConfig setting is logged as a param
  from ``params_json`` as well.

Adding a column is one line in ``TRIAL_COLUMNS`` (or ``ITERATION_COLUMNS``); give it a ``default``
(or accept nulls) so that part files written before it still read: a reader fills a column a
file lacks with nulls. Columns are appended, never reordered, so that files keep their layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pyarrow as pa


@dataclass(frozen=True)
class Column:
    name: str
    type: pa.DataType
    source: str  # "params", "result" or "launch"
    mlflow: str | None = None  # "param", "metric" or None
    default: Any = None  # params columns: the value where a trial's params lack the setting (None: required)


STRING, INT, FLOAT = pa.string(), pa.int64(), pa.float64()
NULL = object()  # a params column's default that reads as null where a trial's params lack the setting
# Section 5.1's errors (nerfloc_core.metrics.PoseErrors): of the final estimate, and of each iteration's
POSE_ERRORS = tuple(Column(name, FLOAT, "result", "metric")
                    for name in ("error_pct", "translation_error_pct", "rotation_error_pct", "rotation_error_deg"))

TRIAL_COLUMNS = (
    Column("trial_id", STRING, "launch"),
    Column("dataset", STRING, "params"),
    Column("sampler", STRING, "params"),
    Column("mode", STRING, "params"),
    Column("n_poses", INT, "params"),
    Column("n_pixels", INT, "params"),
    Column("n_pts", INT, "params"),
    Column("seed", INT, "params"),
    Column("query_view", INT, "result", "param"),
    Column("iterations", INT, "params"),
    Column("sigma_e", FLOAT, "params"),
    *POSE_ERRORS,
    Column("forward_passes", INT, "result", "metric"),  # the paper's count: poses x pixels x points x iterations
    Column("points_evaluated", INT, "result", "metric"),  # null in rows written before it existed
    Column("forward_passes_to_10pct", INT, "result", "metric"),  # null where never reached
    Column("n_pixels_rendered", INT, "result", "metric"),
    Column("wall_seconds", FLOAT, "result", "metric"),
    Column("field", STRING, "launch", "param"),  # "<type>:<field key>"
    Column("status", STRING, "launch"),  # "ok" | "failed"
    Column("error_message", STRING, "launch"),
    Column("attempts", INT, "launch"),
    Column("params_json", STRING, "launch"),  # every TrialConfig setting of the trial
    Column("launch_id", STRING, "launch"),
    Column("attempt_id", STRING, "launch"),  # unique per row
    Column("worker", STRING, "launch"),  # "<node id>/<pid>"
    Column("finished_at", pa.timestamp("us", tz="UTC"), "launch"),
    Column("resampler", STRING, "params", default="paper"),  # null in rows written before it existed: the paper's
    Column("replicate", INT, "params", default=NULL),  # null: the seed's own start
)

ITERATION_COLUMNS = (
    Column("trial_id", STRING, "launch"),
    Column("iteration", INT, "result"),
    *POSE_ERRORS,
    Column("best_weight", FLOAT, "result", "metric"),
    Column("cumulative_forward_passes", INT, "result", "metric"),
    Column("cumulative_points_evaluated", INT, "result"),
    Column("attempt_id", STRING, "launch"),
)


def schema(columns: tuple[Column, ...]) -> pa.Schema:
    """The Arrow schema of a table's columns, in their order."""
    return pa.schema([(c.name, c.type) for c in columns])


def names(columns: tuple[Column, ...], source: str | None = None, mlflow: str | None = None) -> tuple[str, ...]:
    """Names of the columns with that source and MLflow role (None: any), in their order."""
    return tuple(c.name for c in columns if source in (None, c.source) and mlflow in (None, c.mlflow))


def from_params(params: dict) -> dict:
    """The trials row's ``params`` columns of a trial's params (KeyError for a required one missing)."""
    def value(column: Column):
        if column.default is None:
            return params[column.name]
        return params.get(column.name, None if column.default is NULL else column.default)

    return {c.name: value(c) for c in TRIAL_COLUMNS if c.source == "params"}


TRIALS_SCHEMA, ITERATIONS_SCHEMA = schema(TRIAL_COLUMNS), schema(ITERATION_COLUMNS)
