"""MLflow: one parent run per launch, one nested child run per trial.

A child run has every trial setting as a param, the final errors and forward passes as metrics,
the per-iteration errors as step metrics (a tracking trial's per-frame errors and forward passes,
``<name>_by_frame`` with the frame as the step), and tags for the trial id, attempt, status and git
commit. Logging happens on a background thread in batches (``MlflowClient.log_batch``) and never
blocks or fails the grid: if MLflow is unreachable the tracker stops trying, the Parquet results
stay complete, and ``python -m orchestrator.sync_mlflow RESULTS`` later makes MLflow match them.

Default tracking store: ``sqlite:///<results>/mlflow.db`` (results on a local filesystem), else
``./mlflow.db``; ``MLFLOW_TRACKING_URI`` or the grid's ``mlflow.tracking_uri`` choose another
(e.g. an ``mlflow server``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import numbers
import os
import queue
import subprocess
import threading
import time
from pathlib import Path
from urllib.parse import quote

# An unreachable server must fail fast, not retry with back-off for minutes.
os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")  # one line per run otherwise

from mlflow.entities import Metric, Param, RunTag, ViewType  # noqa: E402
from mlflow.exceptions import MlflowException  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

from orchestrator import records  # noqa: E402
from orchestrator.locations import local_path  # noqa: E402
from orchestrator.storage import ResultStore  # noqa: E402

logger = logging.getLogger(__name__)
FINAL_METRICS = records.names(records.TRIAL_COLUMNS, mlflow="metric")
STEP_METRICS = records.names(records.ITERATION_COLUMNS, mlflow="metric")  # logged by iteration
FRAME_METRICS = records.names(records.FRAME_COLUMNS, mlflow="metric")  # logged by frame
ROW_PARAMS = [c for c in records.TRIAL_COLUMNS if c.mlflow == "param"]  # params beside the trial's settings
TAG = "nerfloc."  # prefix of this project's tags
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"
# The MLflow 3.18 UI ignores the experiment-kind tag: it takes the experiment's kind from its
# workflow switch (`?workflowType=` in the URL, else the browser's localStorage, else "genai", whose
# page is "Send your first trace"; `Fi` and `Z0` in its bundle). A shared view (an experiment tag
# `mlflow.sharedViewState.<key>`, opened by `?viewStateShareKey=<key>`) chooses the runs table's
# filter, order, columns and grouping (the UI state keys of its bundle's shared-view list:
# selectedColumns, groupBy, ...); a filter or an order other than by date shows the runs flat, not
# folded under their launch's run. Grouped by the sampler param, each group's row shows its runs'
# average metrics, the runs listed under it; `&compareRunsMode=CHART` opens the view's charts (its
# own, not one per metric): here error_pct against n_poses, a colour per sampler.
VIEW_KEY = "nerfloc_trials"
VIEW = {"searchFilter": f"tags.`{TAG}role` = 'trial'", "orderByKey": "params.`sampler`", "orderByAsc": True,
        "groupBy": {"aggregateFunction": "average", "groupByKeys": [{"mode": "param", "groupByData": "sampler"}]},
        "compareRunSections": [{"uuid": "nerfloc_samplers", "name": "Samplers", "display": True, "isReordered": False,
                                "deleted": False, "isGenerated": False}],
        "compareRunCharts": [{"uuid": "nerfloc_error_by_poses", "type": "SCATTER", "runsCountToCompare": 100,
                              "metricSectionId": "nerfloc_samplers", "deleted": False, "isGenerated": False,
                              "xaxis": {"key": "n_poses", "type": "PARAM"}, "yaxis": {"key": "error_pct", "type": "METRIC"}}],
        "selectedColumns": ["attributes.`Duration`", *(f"params.`{k}`" for k in (
            "dataset", "sampler", "mode", "n_poses", "n_pixels", "n_pts", "seed", "resampler")),
            *(f"metrics.`{k}`" for k in ("error_pct", "translation_error_pct", "rotation_error_deg",
                                         "forward_passes", "wall_seconds"))]}


def resolve_tracking_uri(store: ResultStore, configured: str | None = None) -> str:
    """$MLFLOW_TRACKING_URI, else the grid's setting, else sqlite beside the results."""
    uri = os.environ.get("MLFLOW_TRACKING_URI") or configured
    if uri:
        return uri
    folder = local_path(store.location) or Path.cwd()
    return sqlite_uri(folder / "mlflow.db")


def sqlite_uri(path: Path) -> str:
    """The sqlite URI of a database file, percent-encoded: SQLAlchemy decodes ``%xx`` and cuts the
    path at ``?`` and ``#``, so an unescaped ``.../r%41b`` or ``.../r?x=1`` would name another file."""
    return "sqlite:///" + quote(str(Path(path).absolute()), safe="/")


def results_key(results: str) -> str:
    """The tag value that names a results location in MLflow filters: a hash, so that no path
    (apostrophes, quotes, crafted clauses) is ever written into a filter string."""
    return hashlib.sha256(results.encode("utf-8", "surrogateescape")).hexdigest()[:32]


def literal(value: str) -> str:
    """``value`` quoted for an MLflow filter string. MLflow's filters have no escape for quotes, so
    only ids made of letters, digits and ``._:-`` are accepted (ValueError otherwise)."""
    if not re.fullmatch(r"[A-Za-z0-9._:-]+", value):
        raise ValueError(f"{value!r} cannot go into an MLflow filter string")
    return f"'{value}'"


def git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def run_name(params: dict) -> str:
    """A name that reads in the runs table: ``lego MSERrand pixel 45p 100px 16pts s0`` (then the
    resampler where it is not the paper's, the replicate where the trial has one, and a tracking
    trial's sequence: ``path x8``)."""
    name = "{dataset} {sampler} {mode} {n_poses}p {n_pixels}px {n_pts}pts s{seed}".format(**params)
    if params.get("resampler", "paper") != "paper":
        name += f" {params['resampler']}"
    name += f" r{params['replicate']}" if "replicate" in params else ""
    return name + (f" {params['sequence']} x{params['sequence_length']}" if "sequence_length" in params else "")


def trial_params(row: dict) -> dict:
    """A trial's params: the grid's axes, every setting the trial states (only those its sampler
    and resampler take: ``orchestrator.grid``), and the row's params columns (query view, field)."""
    params = json.loads(row["params_json"])
    params.setdefault("resampler", row.get("resampler") or "paper")
    for column in ROW_PARAMS:  # a failed attempt may have no result (query_view)
        value = row.get(column.name)
        if isinstance(value, str) or is_number(value):
            params[column.name] = int(value) if column.type == records.INT else value
    return params


def trial_times(row: dict) -> tuple[int, int]:
    """(start, end) of a trial in ms since the epoch: it ended at ``finished_at`` after
    ``wall_seconds`` (a failed attempt without a time: both at its end)."""
    end = int(row["finished_at"].timestamp() * 1000)
    seconds = row.get("wall_seconds")
    return (end - int(seconds * 1000) if is_number(seconds) else end), end


def trial_payload(row: dict, iteration_rows: list[dict], commit: str, frame_rows: list[dict] = ()) -> tuple[list, list, list]:
    """(params, metrics, tags) of one trial attempt's child run."""
    params = trial_params(row)
    stamp = trial_times(row)[1]
    metrics = [Metric(key, float(row[key]), stamp, 0) for key in FINAL_METRICS if is_number(row.get(key))]
    metrics += [Metric(f"{key}_by_iteration", float(it[key]), stamp, int(it["iteration"]))
                for it in iteration_rows for key in STEP_METRICS if is_number(it.get(key))]
    metrics += [Metric(f"{key}_by_frame", float(frame[key]), stamp, int(frame["frame"]))
                for frame in frame_rows for key in FRAME_METRICS if is_number(frame.get(key))]
    tags = {"trial_id": row["trial_id"], "attempt_id": row["attempt_id"], "status": row["status"],
            "launch_id": row["launch_id"], "complete": "true"}
    tags = {TAG + k: str(v) for k, v in tags.items()} | {"mlflow.source.git.commit": commit}
    if row["status"] != "ok":
        tags[TAG + "error_message"] = str(row["error_message"])[:4000]
    return ([Param(k, str(v)) for k, v in sorted(params.items())], metrics,
            [RunTag(k, v) for k, v in tags.items()])


def is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and not math.isnan(value)


class MlflowLog:
    """Synchronous MLflow calls for the runs of one results location."""

    def __init__(self, tracking_uri: str, experiment: str, results: str, artifact_root: str | None = None):
        self.client = MlflowClient(tracking_uri)
        self.tracking_uri, self.results, self.commit = tracking_uri, results, git_commit()
        self.key = results_key(results)
        found = self.client.get_experiment_by_name(experiment)
        self.experiment_id = found.experiment_id if found else self.client.create_experiment(
            experiment, artifact_location=artifact_root)
        self.client.set_experiment_tag(self.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
        self.client.set_experiment_tag(self.experiment_id, f"mlflow.sharedViewState.{VIEW_KEY}", json.dumps(VIEW))

    def runs_url(self) -> str:
        """Where the MLflow UI shows this experiment's trial runs as a table: the tracking server
        itself, else ``mlflow ui``'s default address."""
        base = self.tracking_uri if self.tracking_uri.startswith(("http://", "https://")) else "http://127.0.0.1:5000"
        return (f"{base.rstrip('/')}/#/experiments/{self.experiment_id}/runs"
                f"?workflowType=machine_learning&viewStateShareKey={VIEW_KEY}")

    def parent_run(self, launch_id: str, grid_name: str, n_trials: int) -> str:
        """The parent run of a launch (created once, found again by its launch id)."""
        found = self.search(f"tags.`{TAG}launch_id` = {literal(launch_id)} and tags.`{TAG}role` = 'launch'")
        if found:
            return found[0].info.run_id
        run = self.client.create_run(self.experiment_id, run_name=f"launch-{launch_id}", tags={
            TAG + "role": "launch", TAG + "launch_id": launch_id, **self.location_tags(),
            "mlflow.source.git.commit": self.commit})
        self.client.log_batch(run.info.run_id, params=[Param("grid", grid_name), Param("n_trials", str(n_trials))])
        return run.info.run_id

    def log_trial(self, parent_id: str, row: dict, iteration_rows: list[dict], frame_rows: list[dict] = ()) -> None:
        params, metrics, tags = trial_payload(row, iteration_rows, self.commit, frame_rows)
        start, end = trial_times(row)
        run = self.client.create_run(self.experiment_id, start_time=start, run_name=run_name(trial_params(row)), tags={
            "mlflow.parentRunId": parent_id, TAG + "role": "trial", **self.location_tags()})
        chunks = [metrics[i:i + 1000] for i in range(0, len(metrics), 1000)] or [[]]  # log_batch's limit
        for chunk in chunks[:-1]:
            self.client.log_batch(run.info.run_id, metrics=chunk)
        self.client.log_batch(run.info.run_id, metrics=chunks[-1], params=params, tags=tags)  # `complete` last
        self.client.set_terminated(run.info.run_id, "FINISHED" if row["status"] == "ok" else "FAILED", end_time=end)

    def finish_parent(self, parent_id: str, status: str = "FINISHED") -> None:
        self.client.set_terminated(parent_id, status)

    def close_stale_runs(self) -> int:
        """Mark FAILED every run of this results location still RUNNING: runs of a launch that was
        killed. Only the holder of the results lock (a launch, before its first run, or sync) calls this."""
        stale = self.search("attributes.status = 'RUNNING'")
        for run in stale:
            self.client.set_terminated(run.info.run_id, "FAILED")
        return len(stale)

    def location_tags(self) -> dict:
        return {TAG + "results": self.results, TAG + "results_key": self.key}

    def search(self, filter_string: str) -> list:
        """Every active run of this results location matching a filter (built from constants and
        ``literal`` values only). Found by the location's hashed key and checked against its path;
        runs logged before the key existed are found by their path among the runs without one."""
        runs = self._pages(f"tags.`{TAG}results_key` = '{self.key}' and {filter_string}")
        try:
            runs += self._pages(f"tags.`{TAG}results_key` IS NULL and {filter_string}")
        except MlflowException:  # a server too old for IS NULL holds no runs without a key
            pass
        return [r for r in runs if r.data.tags.get(TAG + "results") == self.results]

    def _pages(self, query: str) -> list:
        runs, token = [], None
        while True:
            page = self.client.search_runs([self.experiment_id], query, ViewType.ACTIVE_ONLY,
                                           max_results=5000, page_token=token)
            runs += list(page)
            token = page.token
            if not token:
                return runs

    def trial_runs(self) -> list:
        return self.search(f"tags.`{TAG}role` = 'trial'")


def chart_url(runs_url: str) -> str:
    """The chart view of :meth:`MlflowLog.runs_url`'s runs: error_pct against n_poses, per sampler."""
    return runs_url + "&compareRunsMode=CHART"


class BackgroundTracker:
    """Queue trial results for MLflow on a daemon thread; the first failure switches it off."""

    def __init__(self, connect, launch_id: str, grid_name: str, n_trials: int, store: ResultStore | None = None):
        """``store``: the results, repaired first (``sync``, less this launch's trials) when a
        killed launch left runs RUNNING: the trial it was logging then is logged, its partial run deleted."""
        self._connect, self._launch, self._store = connect, (launch_id, grid_name, n_trials), store
        self._queue: queue.Queue = queue.Queue()
        self.logged, self.error, self.url, self.repaired = 0, None, None, None
        self._thread = threading.Thread(target=self._work, daemon=True, name="mlflow-tracker")
        self._thread.start()

    def log(self, row: dict, iteration_rows: list[dict], frame_rows: list[dict] = ()) -> None:
        if self.error is None:
            self._queue.put((row, iteration_rows, frame_rows))

    def close(self, timeout: float, status: str = "FINISHED") -> None:
        """Let queued trials be logged for up to ``timeout`` seconds, then close the parent run."""
        self._queue.put(("close", status))
        self._thread.join(timeout)
        if self._thread.is_alive() and self.error is None:
            self.error = f"still logging after {timeout:.0f} s"

    def _work(self) -> None:
        try:
            log = self._connect()
            self.url = log.runs_url()
            if log.close_stale_runs() and self._store is not None:
                self.repaired = sync(self._store, log, skip_launch=self._launch[0])
            parent = log.parent_run(*self._launch)
            while True:
                item = self._queue.get()
                if item[0] == "close":
                    log.finish_parent(parent, item[1])
                    return
                log.log_trial(parent, *item)
                self.logged += 1
        except Exception as error:  # noqa: BLE001 - MLflow must never fail the grid
            self.error = f"{type(error).__name__}: {error}".splitlines()[0][:300]
            logger.warning(f"warning: MLflow logging stopped ({self.error}); the Parquet results stay complete: "
                           "run `python -m orchestrator.sync_mlflow RESULTS` later")


PROGRESS_SECONDS = 30.0  # a sync that logs many runs says how far it is at least this often
REPORT_FILES = ("index.html", "report.md", "tables/*.csv", "tables/*.md", "figures/*.png")


def log_report(log: MlflowLog, report: Path, grid_text: str) -> str | None:
    """Attach an aggregated report to the latest launch run of this results location: its page,
    tables (CSV, Markdown), figures (PNG) and the launched grid as artifacts, and the mean error
    of every cell of ``tables/mean_error.csv`` (with the interval columns the table has; a
    tracking grid's: every number of ``tables/tracking.csv``) as metrics
    ``<dataset>/<mode>/<sampler>[/<budget>...]/<column>``. Returns the run id (None: no launch run)."""
    parents = log.search(f"tags.`{TAG}role` = 'launch'")
    if not parents:
        return None
    parent = max(parents, key=lambda r: r.info.start_time).info.run_id
    for pattern in REPORT_FILES:
        for path in sorted(report.glob(pattern)):
            folder = path.parent.relative_to(report).as_posix()
            log.client.log_artifact(parent, str(path), "report" if folder == "." else f"report/{folder}")
    log.client.log_text(parent, grid_text, "grid.yaml")
    metrics = summary_metrics(report / "tables" / "mean_error.csv") + summary_metrics(report / "tables" / "tracking.csv")
    for i in range(0, len(metrics), 1000):
        log.client.log_batch(parent, metrics=metrics[i:i + 1000])
    log.client.set_tag(parent, TAG + "report", "true")
    return parent


def summary_metrics(table: Path) -> list:
    """A metric per cell and numeric column of an aggregate table (its text columns name the cell;
    counts, ``n_*``, are left out); none when the table is absent."""
    import pandas as pd

    if not table.is_file():
        return []
    frame = pd.read_csv(table)
    keys = [c for c in ("dataset", "mode", "sampler") if c in frame] + \
        [c for c in frame if c not in ("dataset", "mode", "sampler") and frame[c].dtype == object]
    values = [c for c in frame if c not in keys and not c.startswith("n_") and frame[c].dtype.kind in "fi"]
    stamp = int(time.time() * 1000)
    return [Metric(re.sub(r"[^\w\-. /]", "_", "/".join(str(row[k]) for k in keys) + f"/{c}"), float(row[c]), stamp, 0)
            for row in frame.to_dict("records") for c in values if is_number(row[c])]


def sync(store: ResultStore, log: MlflowLog, skip_launch: str | None = None) -> dict:
    """Make the child runs of a results location match its trials table exactly.

    Marks FAILED the runs a killed launch left RUNNING, logs the kept attempt of every trial that
    has no complete run, deletes runs of superseded attempts and runs left incomplete by an
    interruption. Idempotent. ``skip_launch``: a launch whose trials its own tracker logs (a
    relaunch repairing what a killed one left).
    """
    log.close_stale_runs()
    trials = store.trials()
    if skip_launch is not None and len(trials):
        trials = trials[trials["launch_id"] != skip_launch]
    iterations, frames = store.iterations(), store.frames()
    kept = dict(zip(trials["attempt_id"], trials.to_dict("records")))
    recorded = set(trials["trial_id"])
    logged = set()
    deleted = kept_unread = 0
    for run in log.trial_runs():
        attempt, trial = run.data.tags.get(TAG + "attempt_id"), run.data.tags.get(TAG + "trial_id")
        complete = run.data.tags.get(TAG + "complete") == "true"
        if complete and attempt in kept and attempt not in logged:
            logged.add(attempt)
        elif complete and store.unreadable and trial not in recorded:
            kept_unread += 1  # its trial may be in a part that did not read: not ours to delete
        else:
            log.client.delete_run(run.info.run_id)
            deleted += 1
    if store.unreadable:
        logger.warning(f"warning: {len(store.unreadable)} part file(s) of {store.location} did not read "
                       f"({', '.join(sorted(store.unreadable))}); the {kept_unread} MLflow run(s) of trials not in the "
                       "readable parts are kept")
    by_attempt = {a: g.to_dict("records") for a, g in iterations.groupby("attempt_id")}
    frames_of = {a: g.sort_values("frame").to_dict("records") for a, g in frames.groupby("attempt_id")}
    parents: dict[str, str] = {}
    missing = [a for a in kept if a not in logged]
    said = time.monotonic()
    for done, attempt in enumerate(missing):
        if time.monotonic() - said >= PROGRESS_SECONDS:
            said = time.monotonic()
            logger.info(f"MLflow sync: {done} of {len(missing)} trial runs logged")
        row = kept[attempt]
        if row["launch_id"] not in parents:
            parents[row["launch_id"]] = log.parent_run(row["launch_id"], "sync", len(trials))
        log.log_trial(parents[row["launch_id"]], row, by_attempt.get(attempt, []), frames_of.get(attempt, []))
    for parent in parents.values():  # stale ones were closed above: a running one is new
        if log.client.get_run(parent).info.status == "RUNNING":
            log.finish_parent(parent)
    return {"trials": len(kept), "already_logged": len(logged), "logged": len(missing), "deleted": deleted}
