"""Run a grid: ``python -m orchestrator.launch GRID.yaml [--dry-run] [--address HEAD] [--retry-failed]``.

Stages: validate the grid (exit 2 on a fault, before Ray starts); check the datasets exist (exit
3 naming the missing ones, unless ``--skip-missing``); lock the results location; skip trials
already done; start or join Ray; train missing fields; run the trials on worker actors while the
driver writes each result to Parquet and queues it for MLflow; summarise; aggregate.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import shlex
import signal
import sys
import time
import uuid
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import yaml

from nerfloc_core import native
from nerfloc_core.logs import add_flags, level_flags, log as logger, setup
from orchestrator.grid import Grid, GridError, TrialSpec, expand, load_grid
from orchestrator.recorder import Recorder

EXIT_BAD_GRID, EXIT_MISSING_DATA, EXIT_LOCKED, EXIT_ALL_FAILED, EXIT_AGGREGATE_FAILED = 2, 3, 4, 5, 6
EXIT_RESULTS_UNWRITABLE = 7
# Ray 2.61's servers (GCS, raylet, object manager, workers' gRPC, agents) listen on loopback only when
# the node's address is 127.0.0.1, but ray.init turns _node_ip_address="127.0.0.1" into the machine's
# external address (resolve_ip_for_localhost, ray/_private/services.py:782) unless this variable is
# false when ray is imported (ray_constants.ENABLE_RAY_CLUSTER; it also stops `ray start --address`).
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


class LaunchError(RuntimeError):
    """A launch that cannot go on; the message says why and what to change."""

    def __init__(self, message: str, code: int = EXIT_BAD_GRID):
        super().__init__(message)
        self.code = code


class Stopped(KeyboardInterrupt):
    """A stop signal (SIGINT, SIGTERM, SIGHUP) reached the launch: it stops as on Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # what a terminal, docker stop or Slurm send
STOPPING = {"caught": False, "signum": None, "writing": False, "deferred": None}


def catch_stop_signals() -> None:
    """Make every stop signal raise Stopped in the main thread (again after ray.init, whose driver
    sets its own SIGTERM handler and an abort-dump handler)."""
    STOPPING["caught"] = True
    for number in STOP_SIGNALS:
        signal.signal(number, on_stop_signal)


def on_stop_signal(signum: int, frame) -> None:
    """The first stop signal raises Stopped; a later one ends the process at once (once the
    results buffer being written is written), with no traceback."""
    if signum == signal.SIGHUP:  # the terminal is gone: writing to it would fail
        for fd in (1, 2):
            if os.isatty(fd):
                os.dup2(os.open(os.devnull, os.O_WRONLY), fd)
    if STOPPING["signum"] is None:
        STOPPING["signum"] = signum
        raise Stopped(signum)
    if STOPPING["writing"]:
        STOPPING["deferred"] = signum
        return
    exit_now(signum)


def exit_now(signum: int) -> None:
    logger.warning(f"\n{signal.Signals(signum).name} again: exiting now; the trials written are kept and the next "
                   "launch closes this launch's MLflow run")
    os._exit(128 + signum)


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m orchestrator.launch", description=__doc__.split("\n")[0])
    parser.add_argument("grid", help="grid YAML file (experiments/*.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a grid setting, e.g. --set field.train.minutes=0.5 (repeatable)")
    parser.add_argument("--dry-run", action="store_true", help="report trials, forward passes, missing data, time; start nothing")
    parser.add_argument("--address", help="join the Ray cluster at this address (default: a local Ray on 127.0.0.1)")
    parser.add_argument("--retry-failed", action="store_true", help="rerun trials recorded as failed")
    parser.add_argument("--skip-missing", action="store_true", help="leave out datasets that are not found")
    parser.add_argument("--data-root", help="folder of the datasets (default: $NERFLOC_DATA_ROOT, the grid's data_root, ./data)")
    parser.add_argument("--results", help="results location, a path or URI (default: the grid's results.dir)")
    parser.add_argument("--models", help="trained-field cache location (default: the grid's results.models)")
    parser.add_argument("--allow-no-auth", action="store_true",
                        help="join an --address cluster even with RAY_AUTH_MODE=disabled (anyone who reaches it can run code)")
    parser.add_argument("--workers", type=positive_int, help="worker slots (default: as many as the cluster fits)")
    parser.add_argument("--no-mlflow", action="store_true", help="do not log to MLflow (Parquet only)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-aggregate", action="store_true", help="do not run orchestrator.aggregate at the end")
    add_flags(parser)
    args = parser.parse_args(argv)
    args.no_progress |= args.quiet  # -q: warnings and errors only, no progress bars either
    return args


@dataclass
class Plan:
    """What a launch will do, worked out before anything starts."""

    grid: Grid
    grid_text: str
    trials: list[TrialSpec]
    missing: list[str]  # datasets not found under the data root
    data_root: str
    results: str
    models: str


def make_plan(args: argparse.Namespace) -> Plan:
    from nerfloc_core.datasets import DATA_ROOT_ENV, resolve_data_root

    grid = load_grid(args.grid, args.set)
    # --data-root, else $NERFLOC_DATA_ROOT, else the grid's data_root, else ./data
    data_root = str(resolve_data_root(args.data_root or os.environ.get(DATA_ROOT_ENV) or grid.data_root).resolve())
    missing = [d.name for d in grid.datasets if d.folder and not (Path(data_root) / d.folder).is_dir()]
    results = args.results or grid.results.dir or f"results/{grid.name}"
    for what, location in (("results", results), ("models", args.models or grid.results.models)):
        if str(location).lower().startswith("memory://"):
            raise LaunchError(f"{what} location {location} is in the launch's own memory: it would vanish when the "
                              "launch ends; give a path or a persistent URI (file://, s3://, gs://, hdfs://)")
    return Plan(grid=grid, grid_text=yaml.safe_dump(grid.model_dump(), sort_keys=False), trials=expand(grid),
                missing=missing, data_root=data_root, results=results,
                models=args.models or grid.results.models)


def check_cluster_auth(allow_no_auth: bool) -> None:
    """A cluster launch needs Ray's token authentication on, unless the user says otherwise."""
    from ray._private.authentication.authentication_utils import is_token_auth_enabled

    try:
        enabled = is_token_auth_enabled()
    except ValueError as error:  # an RAY_AUTH_MODE Ray does not know
        raise LaunchError(str(error)) from error
    if not enabled and not allow_no_auth:
        raise LaunchError("RAY_AUTH_MODE=disabled: without token authentication anyone who reaches the cluster "
                          "can run code on it; unset RAY_AUTH_MODE (token is the default) or pass --allow-no-auth")


HEAD_CONNECT_SECONDS = 10.0  # how long a launch waits to reach an --address head before it gives up


def start_ray(address: str | None) -> None:
    """Join the cluster at ``address``, or start a local Ray on loopback only whose session folder
    (sockets, logs) is private to this user; LaunchError (exit 1) where Ray cannot be reached or
    does not start."""
    import ray
    from ray._private.services import resolve_ip_for_localhost

    if address:
        check_reachable(address)
        init_ray(ray, address=address, include_dashboard=False, log_to_driver=True)
        return
    # always a new local Ray (never a cluster someone else started on this machine), on loopback only
    if resolve_ip_for_localhost("127.0.0.1") != "127.0.0.1":
        raise LaunchError(f"a local Ray would listen on {resolve_ip_for_localhost('127.0.0.1')}, not 127.0.0.1 only: "
                          f"{RAY_LOOPBACK_ENV}=0 must be set before ray is imported (launch.main does this)", 1)
    # log_to_driver: workers' warnings (e.g. the native kernel's fallback) reach the user; Ray folds
    # the same line from many workers into one ("[repeated Nx across cluster]")
    init_ray(ray, address="local", include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=True,
             _temp_dir=private_temp_dir())


def init_ray(ray, **options) -> None:
    """``ray.init(**options)``, its own lines at the launch's level (info at most: Ray's debug lines are many)."""
    try:
        ray.init(**options, logging_level=max(logging.INFO, logger.getEffectiveLevel()))
        if STOPPING["caught"]:
            catch_stop_signals()
    except Exception as error:  # Ray's own failures (a node that timed out starting, ...) come as many types
        last = (str(error).strip().splitlines() or [""])[-1]
        raise LaunchError(f"Ray did not start: {type(error).__name__}: {last}", 1) from error


def check_reachable(address: str) -> None:
    """LaunchError unless something answers at the head's ``host:port`` within HEAD_CONNECT_SECONDS
    (``ray.init`` itself waits for ever for a head that is not there)."""
    import socket

    host, _, port = address.split("://")[-1].rpartition(":")
    if not host or not port.isdigit():
        return  # "auto" and the like: Ray finds the head itself
    try:
        socket.create_connection((host, int(port)), timeout=HEAD_CONNECT_SECONDS).close()
    except OSError as error:
        raise LaunchError(f"cannot reach the Ray head at {address} within {HEAD_CONNECT_SECONDS:g} s "
                          f"({error.strerror or error}): is `ray start --head` running there?", 1) from error


def private_temp_dir() -> str:
    """A new folder only this user can enter (``mkdtemp``: 0700), short enough for the Unix socket
    paths Ray makes under it, deleted at exit: Ray's default ``/tmp/ray`` session folders are
    world-writable, so another user could replace the launch's sockets."""
    import atexit
    import shutil
    import tempfile

    base = tempfile.gettempdir()
    folder = tempfile.mkdtemp(prefix="nerfloc-ray-", dir=base if len(base) <= 40 else "/tmp")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)  # registered before ray.init: runs after Ray's own
    return folder


def check_resources(grid: Grid) -> None:
    from orchestrator.placement import unfit_resources

    res = grid.resources
    unfit = unfit_resources(res.num_cpus, res.num_gpus, res.train_num_gpus)
    if unfit:
        raise LaunchError(f"the cluster cannot run this grid: {'; '.join(unfit)} "
                          "(lower it with --set resources.<name>=..., or add a bigger node)")


def run(plan: Plan, args: argparse.Namespace) -> int:
    from orchestrator.storage import LaunchLocked, ResultStore

    store = ResultStore(plan.results)
    launch_id = f"{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{uuid.uuid4().hex[:6]}"
    with ExitStack() as held:
        try:
            store.check_writable()
            held.enter_context(store.lock(launch_id))
        except LaunchLocked as error:
            logger.error(f"error: {error}")
            return EXIT_LOCKED
        except OSError as error:
            logger.error(f"error: cannot write results to {store.location}: {error}")
            return EXIT_RESULTS_UNWRITABLE
        try:
            return run_locked(plan, args, store, launch_id)
        except LaunchError as error:
            logger.error(f"error: {error}")
            return error.code


class Tee:
    """A text stream that writes to ``stream`` and to ``copy`` (the launch's log)."""

    def __init__(self, stream, copy):
        self.stream, self.copy = stream, copy

    def write(self, text: str) -> int:
        try:
            self.copy.write(text.replace("\r", "\n") if "\r" in text else text)  # progress bars: one line per redraw
        except (OSError, ValueError):
            pass  # the log never stops the launch
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()
        try:
            self.copy.flush()
        except (OSError, ValueError):
            pass

    def __getattr__(self, name):
        return getattr(self.stream, name)


@contextlib.contextmanager
def launch_log(store):
    """Copy the launch's output (stdout and stderr; not the aggregate step's own) to
    ``<results>/launch.log`` (appended; local results only)."""
    from orchestrator.storage import local_path

    folder = local_path(store.location)
    try:
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        log = open(folder / "launch.log", "a", encoding="utf-8", errors="replace") if folder else None
    except OSError:  # results that cannot be written: run() says so
        log = None
    if log is None:
        yield None
        return
    with log:
        log.write(f"--- launch at {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}: {' '.join(sys.argv)}\n")
        out, err = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = Tee(out, log), Tee(err, log)
        try:
            yield folder / "launch.log"
        finally:
            sys.stdout, sys.stderr = out, err


def run_locked(plan: Plan, args: argparse.Namespace, store, launch_id: str) -> int:
    """The launch once it holds the results lock: the trials still to do, run and recorded; the
    exit code."""
    started = time.monotonic()
    todo = trials_to_run(plan, args, store)
    tracker, uri = start_tracker(plan, args, store, launch_id, len(todo))
    recorder, status, signum = None, "FINISHED", None
    try:
        if todo:
            scenes = start_cluster(plan, args)
            from orchestrator import fields_cache
            recorder = Recorder(store, tracker, launch_id, plan.grid.field.type, len(todo), not args.no_progress,
                                {s["key"]: fields_cache.recorded_psnr(s) for s in scenes})
            run_trials(plan, args, todo, scenes, recorder)
    except KeyboardInterrupt:  # Stopped, or what Ray's calls make of it
        status, signum = "KILLED", STOPPING["signum"] or signal.SIGINT
        logger.warning(f"\ninterrupted ({signal.Signals(signum).name}): the finished trials are saved; relaunch the same "
                       "command to resume")
    except BaseException:
        status = "FAILED"  # the launch's MLflow run too
        raise
    finally:
        stop(recorder, tracker, status)
    if recorder and recorder.fallback:
        logger.error(f"error: this launch's results from the first failed write on are in {recorder.fallback}, not in "
              f"{store.location}: move its trials/ and iterations/ part files there")
        return EXIT_RESULTS_UNWRITABLE
    summarise(store, plan, recorder, tracker, uri, time.monotonic() - started)
    if status == "KILLED":
        return 128 + signum
    if recorder and recorder.failed and not recorder.ok:
        logger.error(f"error: every trial of this launch failed ({recorder.failed})")
        return EXIT_ALL_FAILED
    return 0


def trials_to_run(plan: Plan, args: argparse.Namespace, store) -> list[TrialSpec]:
    """Prepare the results location (folders, quarantine, grid.yaml) and say what is left to run:
    the plan's trials less those done (and failed ones, unless --retry-failed) and missing datasets'."""
    try:
        store.makedirs()
        for line in store.quarantine():
            logger.warning(f"warning: unreadable part file set aside in quarantine/, its trials run again: {line}")
        store.write_text("grid.yaml", plan.grid_text)
    except OSError as error:
        raise LaunchError(f"cannot write results to {store.location}: {error}", EXIT_RESULTS_UNWRITABLE) from error
    done = store.finished_ids(args.retry_failed)
    todo = [t for t in plan.trials if t.trial_id not in done and t.dataset.name not in set(plan.missing)]
    logger.info(f"grid {plan.grid.name}: {len(plan.trials)} trials, {len(plan.trials) - len(todo)} already done or skipped, "
          f"{len(todo)} to run; results in {store.location}")
    return todo


def start_tracker(plan: Plan, args: argparse.Namespace, store, launch_id: str, n_trials: int):
    """(the background MLflow tracker, its tracking URI), or (None, None) with nothing to log."""
    from orchestrator import tracking

    grid = plan.grid
    if not n_trials or not grid.mlflow.enabled or args.no_mlflow:
        return None, None
    uri, connect = mlflow_connection(plan, store)
    return tracking.BackgroundTracker(connect, launch_id, grid.name, n_trials, store), uri


def mlflow_connection(plan: Plan, store):
    """(the tracking URI, a function that opens the launch's MLflow experiment for these results)."""
    from orchestrator import tracking

    grid = plan.grid
    uri = tracking.resolve_tracking_uri(store, grid.mlflow.tracking_uri)
    artifacts = tracking.local_path(store.location)
    return uri, lambda: tracking.MlflowLog(uri, grid.mlflow.experiment or grid.name, store.canonical,
                                           str(artifacts / "mlartifacts") if artifacts else None)


def report_to_mlflow(plan: Plan, args: argparse.Namespace) -> None:
    """Attach the aggregated report to the latest launch run (tracking.log_report); a failure is a warning."""
    from orchestrator import tracking
    from orchestrator.storage import ResultStore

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


def start_cluster(plan: Plan, args: argparse.Namespace) -> list[dict]:
    """Start (or join) Ray, check the grid fits it, and make the missing fields (the fields stage);
    returns the scenes (orchestrator.runner) of the datasets present."""
    from orchestrator import fields_cache

    grid, res = plan.grid, plan.grid.resources
    start_ray(args.address)
    check_resources(grid)
    scenes = [fields_cache.scene_for(grid, d, plan.data_root, plan.models)
              for d in grid.datasets if d.name not in set(plan.missing)]
    trained, rendered = fields_cache.prepare(scenes, res.num_cpus, res.train_num_gpus, not args.no_progress)
    if trained or rendered:
        logger.info(f"fields stage done: trained {trained} field(s), rendered {rendered} dataset(s)")
    return scenes


def run_trials(plan: Plan, args: argparse.Namespace, todo: list[TrialSpec], scenes: list[dict],
               recorder: Recorder) -> None:
    """Run ``todo`` on worker actors (orchestrator.placement), each outcome going to ``recorder``."""
    from orchestrator.placement import Pending, Scheduler
    from orchestrator.runner import LocaliseRunner, TrackRunner

    res = plan.grid.resources
    specs = {t.trial_id: t for t in todo}
    runner = LocaliseRunner(res.batch_trials) if plan.grid.sequence is None else TrackRunner()
    scheduler = Scheduler(runner, {s["key"]: s for s in scenes}, res.num_cpus,
                          res.num_gpus, args.workers or res.workers, res.trials_per_call, res.max_retries,
                          res.stall_seconds)
    scheduler.run([Pending(t.trial_id, t.field_key, t.work) for t in todo],
                  lambda p, o: recorder.add(specs[p.trial_id], p, o), recorder.tick, recorder.warn)


MLFLOW_CLOSE_SECONDS = {"KILLED": 3.0}  # after Ctrl-C: what is not logged by then, sync_mlflow logs later


def stop(recorder: Recorder | None, tracker, status: str) -> None:
    """Write what the recorder holds, close the MLflow run with ``status`` (waiting up to 60 s, a
    few seconds after Ctrl-C), stop Ray."""
    import ray

    STOPPING["writing"] = True  # a second stop signal now waits for the buffer to be written
    try:
        if recorder:
            recorder.close()
    except BaseException:
        status = "FAILED"
        raise
    finally:
        STOPPING["writing"] = False
        if STOPPING["deferred"] is not None:
            exit_now(STOPPING["deferred"])
        try:
            if tracker:
                tracker.close(timeout=MLFLOW_CLOSE_SECONDS.get(status, 60.0), status=status)
        finally:
            if ray.is_initialized():
                ray.shutdown()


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
        from orchestrator.tracking import chart_url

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
            lines.append(f"MLflow samplers chart (error_pct against n_poses): open {chart_url(tracker.url)}")
    logger.info("\n".join(lines))


HEARTBEAT_SECONDS = 25.0  # a stage with nothing else to say says it is still going this often


def wait(process, seconds: float) -> int | None:
    """The exit code of ``process``, or None if it still runs after ``seconds``."""
    import subprocess

    try:
        return process.wait(seconds)
    except subprocess.TimeoutExpired:
        return None


def report_dir(results: str, grid_name: str) -> Path:
    """Where a launch's aggregate writes: ``<results>/report`` (local results) or ``reports/<grid name>``."""
    from orchestrator.storage import local_path

    local = local_path(results)
    return local / "report" if local else Path("reports") / grid_name


def aggregate(results: str, grid_name: str) -> bool:
    """Run orchestrator.aggregate on the results; its output goes to ``<results>/report`` (local
    results) or ``reports/<grid name>``. True when it succeeded."""
    import subprocess

    out = str(report_dir(results, grid_name))
    logger.info(f"aggregate: building the report in {out} ...")
    process = subprocess.Popen([sys.executable, "-m", "orchestrator.aggregate", results, "--out", out, *level_flags()])
    started = time.monotonic()
    while (code := wait(process, HEARTBEAT_SECONDS)) is None:  # never 30 s without a line
        logger.info(f"aggregate: still building the report ({time.monotonic() - started:.0f} s so far)")
    logger.info(f"aggregate: {'tables and figures in ' + out if code == 0 else f'failed (exit {code})'}")
    return code == 0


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
        from orchestrator.estimate import dry_run  # imports Ray: only once RAY_LOOPBACK_ENV is set

        try:
            logger.info(dry_run(plan, args.workers, args.skip_missing, lambda: start_ray(args.address)))
        except LaunchError as error:  # Ray did not start for the calibration
            logger.error(f"error: {error}")
            return error.code
        return 0
    if plan.missing and not args.skip_missing:
        logger.error(f"error: dataset(s) not found under the data root {plan.data_root}: {', '.join(plan.missing)} "
              "(set --data-root or $NERFLOC_DATA_ROOT, or pass --skip-missing to leave them out)")
        return EXIT_MISSING_DATA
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
