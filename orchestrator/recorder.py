"""The driver's record of finished trials: Parquet rows (``trial_rows``), MLflow, the progress bar.

Every outcome a worker returns becomes one trials row and its iterations rows (a tracking trial's:
its frames rows; the columns of ``orchestrator.records``), buffered and written as one part
file every ``FLUSH_SECONDS`` (or ``FLUSH_ROWS`` rows); a row goes to MLflow only once its part
file is written, so MLflow holds only what Parquet holds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import tempfile
import time
import uuid
from pathlib import Path

import pyarrow as pa
from tqdm import tqdm

from orchestrator import records
from orchestrator.grid import TrialSpec
from orchestrator.storage import ResultStore, utc_now
from orchestrator.tracking import BackgroundTracker, MlflowLog, sqlite_uri

FLUSH_SECONDS, FLUSH_ROWS = 2.0, 256
TRACK = records.names(records.TRIAL_COLUMNS, source="track")  # null in a localisation trial's row
LINE_SECONDS = 25.0  # without a progress bar, a line this often
logger = logging.getLogger(__name__)


def trial_rows(spec, outcome: dict, attempts: int, launch_id: str, field: str,
               field_psnr: dict | None = None) -> tuple[dict, list[dict]]:
    """The trials row and iterations rows of one finished trial attempt (a grid TrialSpec and a
    worker outcome, see orchestrator.runner). ``field_psnr``: field key -> the field's recorded
    test PSNRs as JSON (``fields_cache.recorded_psnr``)."""
    attempt_id = uuid.uuid4().hex
    row = {**records.from_params(spec.params, spec.sequence), **dict.fromkeys(TRACK), **outcome["metrics"],
           "trial_id": spec.trial_id, "field": f"{field}:{spec.field_key}", "status": outcome["status"],
           "error_message": outcome["error_message"], "attempts": attempts,
           "params_json": json.dumps(spec.params, sort_keys=True), "launch_id": launch_id,
           "attempt_id": attempt_id, "worker": outcome.get("worker"), "finished_at": utc_now(),
           "field_test_psnr": (field_psnr or {}).get(spec.field_key)}
    iterations = [{**it, "trial_id": spec.trial_id, "attempt_id": attempt_id} for it in outcome["iterations"]]
    return row, iterations


def frame_rows(row: dict, outcome: dict) -> list[dict]:
    """The frames rows of a tracking trial's attempt (its trials ``row``); none for a localisation trial."""
    return [{**frame, "trial_id": row["trial_id"], "attempt_id": row["attempt_id"]} for frame in outcome.get("frames", [])]


class Recorder:
    """The driver's side of every finished trial: Parquet (buffered, flushed every few seconds),
    MLflow (queued once its Parquet part is written: MLflow holds only what Parquet holds), and
    the progress bar."""

    def __init__(self, store, tracker, launch_id: str, field_name: str, total: int, progress: bool,
                 field_psnr: dict | None = None, lines: bool = True):
        """``progress``: a progress bar, else (with ``lines``) a line every LINE_SECONDS."""
        self.store, self.tracker, self.launch_id, self.field_name = store, tracker, launch_id, field_name
        self.field_psnr = field_psnr or {}  # field key -> its recorded test PSNRs (JSON)
        self.trials, self.unlogged = [], []
        self.fallback = None  # where results went when the results location could not be written
        self.last_flush = time.monotonic()
        self.ok = self.failed = self.forward_passes = 0
        self.started = self.last_line = time.monotonic()
        self.progress, self.lines, self.total = progress, lines, total
        self.bar = tqdm(total=total, unit="trial", disable=not progress, dynamic_ncols=True, mininterval=0.5)

    def add(self, spec: TrialSpec, pending, outcome: dict) -> None:
        row, iterations = trial_rows(spec, outcome, pending.attempts, self.launch_id, self.field_name,
                                     self.field_psnr)
        self.trials.append(row)
        self.unlogged.append((row, iterations, frame_rows(row, outcome)))
        if row["status"] == "ok":
            self.ok += 1
            self.forward_passes += row["forward_passes"] or 0
        else:
            self.failed += 1
            self.warn(f"trial {row['trial_id']} failed after {row['attempts']} attempts: "
                      f"{(row['error_message'] or '').splitlines()[0]}")
        elapsed = max(time.monotonic() - self.started, 1e-9)
        self.bar.set_postfix(failed=self.failed, fp_per_s=f"{self.forward_passes / elapsed:.3g}", refresh=False)
        self.bar.update(1)
        self.tick()

    def warn(self, message: str) -> None:
        logger.warning(f"warning: {message}")

    def tick(self) -> None:
        if self.lines and not self.progress and time.monotonic() - self.last_line >= LINE_SECONDS:
            self.last_line = time.monotonic()
            elapsed = time.monotonic() - self.started
            logger.info(f"trials: {self.ok + self.failed} of {self.total} done ({self.failed} failed) in {elapsed:.0f} s, "
                        f"{self.forward_passes / max(elapsed, 1e-9):.3g} forward passes/s")
        if self.trials and (len(self.trials) >= FLUSH_ROWS or time.monotonic() - self.last_flush >= FLUSH_SECONDS):
            self.flush()

    def flush(self) -> None:
        written = self.write(self.unlogged)
        for row, iterations, frames in written if self.tracker else []:
            self.tracker.log(row, iterations, frames)
        self.trials, self.unlogged = [], []
        self.last_flush = time.monotonic()

    def write(self, finished: list[tuple[dict, list[dict], list[dict]]]) -> list[tuple[dict, list[dict], list[dict]]]:
        """Write ``finished`` (trials rows with their iterations and frames rows) as one part file; where a
        row cannot be stored (a value its column cannot hold), each trial alone, leaving out (with a
        warning) only those that cannot. Returns what was written."""
        try:
            self.write_rows([row for row, _, _ in finished], [it for _, its, _ in finished for it in its],
                            [f for _, _, frames in finished for f in frames])
            return finished
        except (ValueError, TypeError, OverflowError, pa.ArrowException) as error:
            if len(finished) > 1:
                return [kept for one in finished for kept in self.write([one])]
            self.warn(f"trial {finished[0][0]['trial_id']} cannot be recorded ({type(error).__name__}: {error}); "
                      "it is not saved and runs again at the next launch")
            return []

    def write_rows(self, trials: list[dict], iterations: list[dict], frames: list[dict] = ()) -> None:
        try:
            self.store.write(trials, iterations, frames)
        except OSError as error:  # keep this launch's results: write them elsewhere from now on
            self.store = self.fallback_store(error)
            self.store.write(trials, iterations, frames)

    def fallback_store(self, error: OSError):
        """A results location in the working directory (else the temporary one) for the rest of the launch."""
        for folder in (Path.cwd(), Path(tempfile.gettempdir())):
            store = ResultStore(folder / f"nerfloc-unsaved-{self.launch_id}")
            try:
                store.check_writable()
            except OSError:
                continue
            self.warn(f"cannot write results to {self.store.location} ({error}); this launch's results go to "
                      f"{store.location} from now on: move its trials/ and iterations/ part files there once it works")
            self.fallback = store.location
            return store
        raise error

    def close(self) -> None:
        if self.trials:
            self.flush()
        self.bar.close()


@contextlib.contextmanager
def scratch_recorder(grid, trials: int, mlflow: bool):
    """A Recorder of ``trials`` outcomes of ``grid`` (an orchestrator.grid.Grid) as a launch's driver
    has one (Parquet, and with ``mlflow`` a background MLflow tracker), into a temporary results
    location and sqlite store, closed and removed on exit: the dry run's calibration records its
    trials with it, so that they share the CPU with the recording as a launch's trials do."""
    with tempfile.TemporaryDirectory(prefix="nerfloc-calibration-") as folder:
        store = ResultStore(folder)
        tracker = BackgroundTracker(lambda: MlflowLog(sqlite_uri(Path(folder) / "mlflow.db"), grid.name,
                                                      store.canonical), "calibration", grid.name, trials) \
            if mlflow else None
        recorder = Recorder(store, tracker, "calibration", grid.field.recorded_type, trials, progress=False,
                            lines=False)
        try:
            yield recorder
        finally:
            recorder.close()
            if tracker is not None:
                tracker.close(60)
