"""Make MLflow match a results location: ``python -m orchestrator.sync_mlflow RESULTS``.

Logs a child run for every trial in the Parquet trials table that has none (e.g. because the
tracking server was down during the launch), deletes runs of superseded attempts and runs an
interruption left incomplete. Running it again changes nothing. It holds the results lock, so it
does not run beside a launch on the same results.
"""

from __future__ import annotations

import argparse
import signal
import sys

from nerfloc_core.logs import log as logger, setup
from orchestrator.cli import sync_mlflow_parser
from orchestrator.grid import GridError, parse_yaml
from orchestrator.locations import read_file
from orchestrator.storage import LaunchLocked, ResultStore
from orchestrator.launch_report import report_dir
from orchestrator.tracking import MlflowLog, chart_url, local_path, log_report, resolve_tracking_uri, sync


def grid_settings(store: ResultStore) -> dict:
    """The launched grid's name and MLflow settings, from the copy a launch keeps in the results
    (read within the grid loader's limits)."""
    where = store.path("grid.yaml")
    text = read_file(store.fs, where).decode("utf-8", errors="replace")
    grid = parse_yaml(text, f"{where}: ")
    if not isinstance(grid, dict) or not isinstance(grid.get("name"), str):
        raise GridError(f"{where}: not a launched grid (no mapping with a 'name'; empty or cut short?)")
    mlflow = grid.get("mlflow") or {}
    if not isinstance(mlflow, dict):
        raise GridError(f"{where}: 'mlflow' must be a mapping of settings, got {type(mlflow).__name__}")
    return {"name": grid["name"], **mlflow}


def main(argv=None) -> int:
    args = sync_mlflow_parser().parse_args(argv)
    setup(args)
    previous = signal.signal(signal.SIGALRM, out_of_time)
    signal.setitimer(signal.ITIMER_REAL, args.timeout)
    try:
        return sync_results(args)
    except SyncTimeout:
        logger.error(f"error: MLflow sync of {args.results} not done after {args.timeout:g} s (--timeout); what was logged "
              "stays, and running it again goes on from there")
        return 5
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


class SyncTimeout(BaseException):  # not an Exception: MLflow's client wraps those
    pass


def out_of_time(signum, frame):
    raise SyncTimeout


def sync_results(args: argparse.Namespace) -> int:
    store = ResultStore(args.results)
    try:
        settings = grid_settings(store)
    except (OSError, GridError) as error:
        logger.error(f"error: cannot read the launched grid of {store.location}: {error}")
        return 2
    uri = args.tracking_uri or resolve_tracking_uri(store, settings.get("tracking_uri"))
    artifacts = local_path(store.location)
    try:
        with store.lock("sync_mlflow"):
            log = MlflowLog(uri, args.experiment or settings.get("experiment") or settings["name"], store.canonical,
                            str(artifacts / "mlartifacts") if artifacts else None)
            counts = sync(store, log)
            report = report_dir(store.location, settings["name"])
            attached = (report / "index.html").is_file() and log_report(
                log, report, read_file(store.fs, store.path("grid.yaml")).decode("utf-8", errors="replace"))
    except LaunchLocked as error:
        logger.error(f"error: {error}")
        return 4
    logger.info(f"MLflow at {uri}: {counts['trials']} trials, {counts['already_logged']} already logged, "
          f"{counts['logged']} logged now, {counts['deleted']} stale runs deleted"
          + (f"; the report in {report} attached to the launch run {attached}" if attached else ""))
    logger.info(f"MLflow runs table: open {log.runs_url()}")
    logger.info(f"MLflow samplers chart (error_pct against n_poses): open {chart_url(log.runs_url())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
