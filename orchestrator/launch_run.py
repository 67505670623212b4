"""A launch's run once planned: the results lock, the trials still to do run on the workers
while the driver records each outcome, the stop, the exit code."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
import uuid
from contextlib import ExitStack

import ray

from nerfloc_core.logs import log as logger
from orchestrator import fields_cache
from orchestrator.cluster import start_cluster
from orchestrator.exits import EXIT_ALL_FAILED, EXIT_LOCKED, EXIT_RESULTS_UNWRITABLE, LaunchError
from orchestrator.grid import TrialSpec
from orchestrator.launch_report import start_tracker, summarise
from orchestrator.placement import Pending, Scheduler
from orchestrator.plan import Plan
from orchestrator.recorder import Recorder
from orchestrator.runner import LocaliseRunner, TrackRunner
from orchestrator.scene import Scene
from orchestrator.locations import local_path
from orchestrator.storage import LaunchLocked, ResultStore
from orchestrator.stopping import STOPPING, exit_now


def run(plan: Plan, args: argparse.Namespace) -> int:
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
            recorder = Recorder(store, tracker, launch_id, plan.grid.field.recorded_type, len(todo), not args.no_progress,
                                {s.key: fields_cache.recorded_psnr(s) for s in scenes})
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


def run_trials(plan: Plan, args: argparse.Namespace, todo: list[TrialSpec], scenes: list[Scene],
               recorder: Recorder) -> None:
    """Run ``todo`` on worker actors (orchestrator.placement), each outcome going to ``recorder``."""
    res = plan.grid.resources
    specs = {t.trial_id: t for t in todo}
    runner = LocaliseRunner(res.batch_trials) if plan.grid.sequence is None else TrackRunner()
    scheduler = Scheduler(runner, {s.key: s for s in scenes}, res.num_cpus,
                          res.num_gpus, args.workers or res.workers, res.trials_per_call, res.max_retries,
                          res.stall_seconds)
    scheduler.run([Pending(t.trial_id, t.field_key, t.work) for t in todo],
                  lambda p, o: recorder.add(specs[p.trial_id], p, o), recorder.tick, recorder.warn)


MLFLOW_CLOSE_SECONDS = {"KILLED": 3.0}  # after Ctrl-C: what is not logged by then, sync_mlflow logs later


def stop(recorder: Recorder | None, tracker, status: str) -> None:
    """Write what the recorder holds, close the MLflow run with ``status`` (waiting up to 60 s, a
    few seconds after Ctrl-C), stop Ray."""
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

