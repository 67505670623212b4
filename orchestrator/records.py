"""The one definition of a trial's records: the trials row, the iterations rows and the frames rows.

Each column has a name, an Arrow type (the Parquet schema, ``storage.TABLES``), a source and what
MLflow makes of it:

- source ``params``: the trial's TrialConfig setting of that name (``TrialSpec.params``; ``default``
  where the params may lack it, e.g. rows of trials launched before the setting existed);
  ``result``: the attribute of that name of the worker's ``TrialResult`` (trials) or of each of
  its iterations (iterations), which ``runner.success`` returns; ``launch``: what the driver
  adds (ids, status, field, times; ``recorder.trial_rows``); ``sequence``: a tracking trial's
  sequence setting of that name (``TrialSpec.sequence``; its ``kind`` and ``length`` are the
  columns ``sequence`` and ``sequence_length``), null for a localisation trial; ``track``: a tracking trial's summary over its
  frames (``runner.TrackRunner``), null for a localisation trial.
- A tracking trial (a grid with ``sequence``) has one frames row per frame (``FRAME_COLUMNS``,
  source ``result``: the attribute of that name of ``nerfloc_core.track.FrameResult``; MLflow logs
  their metrics by frame as ``<name>_by_frame``) and no iterations rows. Its trials row holds the
  summary: the Section 5.1 errors are their means over the frames after the first, the forward
  passes and seconds their sums over every frame, ``query_view`` the sequence's first test view (a
  path's) or null (views); the other result columns are null.
- mlflow ``param`` / ``metric`` (``tracking.trial_payload``; iterations' metrics are logged by
  iteration as ``<name>_by_iteration``), or None. Every TrialConfig setting is logged as a param
  from ``params_json`` as well.

Adding a column is one line in ``TRIAL_COLUMNS`` (or ``ITERATION_COLUMNS``, ``FRAME_COLUMNS``); give it a ``default``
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
    source: str  # "params", "result", "launch", "sequence" or "track"
    mlflow: str | None = None  # "param", "metric" or None
    default: Any = None  # params columns: the value where a trial's params lack the setting (None: required)


STRING, INT, FLOAT = pa.string(), pa.int64(), pa.float64()
NULL = object()  # a params column's default that reads as null where a trial's params lack the setting
# Section 5.1's errors (nerfloc_core.localise.metrics.PoseErrors): of the final estimate, and of each iteration's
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
    # tracking trials only (null in every other row): the sequence's settings and summary
    Column("sequence", STRING, "sequence", "param"),  # its kind: "path" or "views"
    Column("sequence_length", INT, "sequence", "param"),  # frames
    Column("motion_rotation_deg", FLOAT, "sequence", "param"),
    Column("motion_translation", FLOAT, "sequence", "param"),
    Column("first_iterations", INT, "sequence", "param"),  # null: the grid's iterations
    Column("frames_lost", INT, "track", "metric"),  # frames after the first with error above LOST_PCT
    Column("forward_passes_per_frame", FLOAT, "track", "metric"),  # over every frame
    Column("field_test_psnr", STRING, "launch", "param"),  # JSON: the trained field's test PSNRs (dB) as its training recorded them; null: none recorded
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


FRAME_COLUMNS = (
    Column("trial_id", STRING, "launch"),
    Column("frame", INT, "result"),  # 0-based, in sequence order
    Column("name", STRING, "result"),  # the frame's image name
    *POSE_ERRORS,  # null without ground truth
    Column("forward_passes", INT, "result", "metric"),
    Column("iterations", INT, "result"),
    Column("wall_seconds", FLOAT, "result", "metric"),
    Column("pose_json", STRING, "result"),  # the estimate, (4, 4) camera-to-world, OpenGL axes, as JSON
    Column("attempt_id", STRING, "launch"),
)


def schema(columns: tuple[Column, ...]) -> pa.Schema:
    """The Arrow schema of a table's columns, in their order."""
    return pa.schema([(c.name, c.type) for c in columns])


def names(columns: tuple[Column, ...], source: str | None = None, mlflow: str | None = None) -> tuple[str, ...]:
    """Names of the columns with that source and MLflow role (None: any), in their order."""
    return tuple(c.name for c in columns if source in (None, c.source) and mlflow in (None, c.mlflow))


def from_params(params: dict, sequence: dict | None = None) -> dict:
    """The trials row's ``params`` columns of a trial's params (KeyError for a required one
    missing), and its ``sequence`` columns of a tracking trial's sequence settings (else null)."""
    def value(column: Column):
        if column.default is None:
            return params[column.name]
        return params.get(column.name, None if column.default is NULL else column.default)

    settings = {} if sequence is None else {**sequence, "sequence": sequence["kind"], "sequence_length": sequence["length"]}
    return {c.name: value(c) for c in TRIAL_COLUMNS if c.source == "params"} | \
        {c.name: settings.get(c.name) for c in TRIAL_COLUMNS if c.source == "sequence"}


TRIALS_SCHEMA, ITERATIONS_SCHEMA, FRAMES_SCHEMA = schema(TRIAL_COLUMNS), schema(ITERATION_COLUMNS), schema(FRAME_COLUMNS)
