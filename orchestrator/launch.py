"""Run a grid: ``python -m orchestrator.launch GRID.yaml [--dry-run] [--address HEAD] [--retry-failed]``.

Stages: validate the grid (exit 2 on a fault, before Ray starts); check the datasets exist (exit
3 naming the missing ones, unless ``--skip-missing``); lock the results location; skip trials
already done; start or join Ray; train missing fields; run the trials on worker actors while the
driver writes each result to Parquet and queues it for MLflow; summarise; aggregate.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from nerfloc_core.render import native
from nerfloc_core.logs import log as logger, setup
from orchestrator.cli import launch_parser
from orchestrator.cluster import RAY_LOOPBACK_ENV, check_cluster_auth
from orchestrator.exits import EXIT_AGGREGATE_FAILED, EXIT_ALL_FAILED, EXIT_BAD_GRID, EXIT_MISSING_DATA, LaunchError
from orchestrator.grid import GridError
from orchestrator.plan import make_plan
from orchestrator.stopping import STOP_SIGNALS, STOPPING, catch_stop_signals


def parse_args(argv=None) -> argparse.Namespace:
    args = launch_parser().parse_args(argv)
    args.no_progress |= args.quiet  # -q: warnings and errors only, no progress bars either
    return args


def main(argv=None) -> int:
    """The launch, stopped cleanly by any stop signal: exit 128 + the signal's number."""
    previous = {number: signal.getsignal(number) for number in STOP_SIGNALS}
    catch_stop_signals()
    try:
        return launch(argv)
    except KeyboardInterrupt:  # a stop signal outside the trials (while planning, or while stopping)
        signum = STOPPING["signum"] or signal.SIGINT
        logger.warning(f"\nstopped ({signal.Signals(signum).name})")
        return 128 + signum
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        STOPPING.update(caught=False, signum=None, writing=False, deferred=None)


def launch(argv=None) -> int:
    args = parse_args(argv)
    setup(args)
    try:
        native.setting()  # refused here, not in every trial
    except ValueError as error:
        logger.error(f"error: {error}")
        return EXIT_BAD_GRID
    if not args.address:
        os.environ[RAY_LOOPBACK_ENV] = "0"  # before ray is imported: see start_ray
    try:
        plan = make_plan(args)
        if args.address and not args.dry_run:
            check_cluster_auth(args.allow_no_auth)
    except (GridError, LaunchError) as error:
        logger.error(f"error: {error}")
        return EXIT_BAD_GRID
    if args.dry_run:
        from orchestrator.cluster import start_ray
        from orchestrator.estimate import dry_run  # imports Ray: only once RAY_LOOPBACK_ENV is set

        try:
            logger.info(dry_run(plan, args.workers, args.skip_missing, lambda: start_ray(args.address),
                                not args.no_mlflow))
        except LaunchError as error:  # Ray did not start for the calibration
            logger.error(f"error: {error}")
            return error.code
        return 0
    if plan.missing and not args.skip_missing:
        logger.error(f"error: dataset(s) not found under the data root {plan.data_root}: {', '.join(plan.missing)} "
              "(set --data-root or $NERFLOC_DATA_ROOT, or pass --skip-missing to leave them out)")
        return EXIT_MISSING_DATA
    # imported here: Ray reads RAY_LOOPBACK_ENV (set above) when it is imported, and a dry run needs
    # neither Ray nor MLflow, which take seconds to import
    from orchestrator.launch_report import aggregate, report_to_mlflow
    from orchestrator.launch_run import launch_log, run
    from orchestrator.storage import ResultStore

    with launch_log(ResultStore(plan.results)):
        code = run(plan, args)
        if code in (0, EXIT_ALL_FAILED) and not args.no_aggregate:
            if not aggregate(plan.results, plan.grid.name):
                return code or EXIT_AGGREGATE_FAILED
            report_to_mlflow(plan, args)
        return code


if __name__ == "__main__":
    sys.exit(main())
