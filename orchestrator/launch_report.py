"""What a launch tells at its end: the summary, the MLflow tracker and links, the aggregated
report (``orchestrator.aggregate`` in a child process) and its copy in MLflow."""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path

from nerfloc_core.logs import level_flags, log as logger
from orchestrator import tracking
from orchestrator.plan import Plan
from orchestrator.locations import local_path
from orchestrator.storage import ResultStore


def start_tracker(plan: Plan, args: argparse.Namespace, store, launch_id: str, n_trials: int):
    """(the background MLflow tracker, its tracking URI), or (None, None) with nothing to log."""
    grid = plan.grid
    if not n_trials or not grid.mlflow.enabled or args.no_mlflow:
        return None, None
    uri, connect = mlflow_connection(plan, store)
    return tracking.BackgroundTracker(connect, launch_id, grid.name, n_trials, store), uri


def mlflow_connection(plan: Plan, store):
    """(the tracking URI, a function that opens the launch's MLflow experiment for these results)."""
    grid = plan.grid
    uri = tracking.resolve_tracking_uri(store, grid.mlflow.tracking_uri)
    artifacts = tracking.local_path(store.location)
    return uri, lambda: tracking.MlflowLog(uri, grid.mlflow.experiment or grid.name, store.canonical,
                                           str(artifacts / "mlartifacts") if artifacts else None)


def report_to_mlflow(plan: Plan, args: argparse.Namespace) -> None:
    """Attach the aggregated report to the latest launch run (tracking.log_report); a failure is a warning."""
    if not plan.grid.mlflow.enabled or args.no_mlflow:
        return
    store = ResultStore(plan.results)
    uri, connect = mlflow_connection(plan, store)
    try:
        run_id = tracking.log_report(connect(), report_dir(plan.results, plan.grid.name), plan.grid_text)
    except Exception as error:  # noqa: BLE001 - MLflow never fails the launch
        logger.warning(f"warning: the report was not attached to MLflow ({type(error).__name__}: {error})".splitlines()[0])
        return
    if run_id:
        logger.info(f"MLflow: report, tables, figures and grid.yaml attached to the launch run {run_id}")


def summarise(store, plan: Plan, recorder, tracker, uri: str | None, seconds: float) -> None:
    trials = store.trials()
    wanted = {t.trial_id for t in plan.trials}
    present = trials[trials["trial_id"].isin(wanted)]
    ok = int((present["status"] == "ok").sum())
    lines = [f"done in {seconds:.1f} s: this launch ran {recorder.ok + recorder.failed if recorder else 0} trials "
             f"({recorder.failed if recorder else 0} failed)",
             f"grid {plan.grid.name}: {ok} of {len(wanted)} trials ok, {len(present) - ok} failed; "
             f"results (Parquet): {store.location}/trials, {store.location}/iterations"]
    if tracker:
        if tracker.repaired and tracker.repaired["logged"] + tracker.repaired["deleted"]:
            lines.append(f"MLflow: repaired what a killed launch left: {tracker.repaired['logged']} trial run(s) "
                         f"logged, {tracker.repaired['deleted']} partial run(s) deleted")
        state = "all logged" if tracker.error is None else f"incomplete ({tracker.error}); run " \
                f"`python -m orchestrator.sync_mlflow {store.location}`"
        lines.append(f"MLflow: {tracker.logged} child runs logged to {uri}, {state}")
        if tracker.url:
            serve = "" if uri.startswith(("http://", "https://")) else \
                f"`mlflow ui --backend-store-uri {shlex.quote(uri)}`, then "
            lines.append(f"MLflow runs table: {serve}open {tracker.url}")
            lines.append(f"MLflow samplers chart (error_pct against n_poses): open {tracking.chart_url(tracker.url)}")
    logger.info("\n".join(lines))


HEARTBEAT_SECONDS = 25.0  # a stage with nothing else to say says it is still going this often


def wait(process, seconds: float) -> int | None:
    """The exit code of ``process``, or None if it still runs after ``seconds``."""
    try:
        return process.wait(seconds)
    except subprocess.TimeoutExpired:
        return None


def report_dir(results: str, grid_name: str) -> Path:
    """Where a launch's aggregate writes: ``<results>/report`` (local results) or ``reports/<grid name>``."""
    local = local_path(results)
    return local / "report" if local else Path("reports") / grid_name


def aggregate(results: str, grid_name: str) -> bool:
    """Run orchestrator.aggregate on the results; its output goes to ``<results>/report`` (local
    results) or ``reports/<grid name>``. True when it succeeded."""
    out = str(report_dir(results, grid_name))
    logger.info(f"aggregate: building the report in {out} ...")
    process = subprocess.Popen([sys.executable, "-m", "orchestrator.aggregate", results, "--out", out, *level_flags()])
    started = time.monotonic()
    while (code := wait(process, HEARTBEAT_SECONDS)) is None:  # never 30 s without a line
        logger.info(f"aggregate: still building the report ({time.monotonic() - started:.0f} s so far)")
    logger.info(f"aggregate: {'tables and figures in ' + out if code == 0 else f'failed (exit {code})'}")
    return code == 0

