"""Parquet results, the source of truth: written by the launch driver only, read by anyone.

Layout under a results location (a local path, or a URI pyarrow understands: ``file://``,
``s3://``, ``gs://``, ``hdfs://``; any other fsspec protocol through pyarrow's fsspec handler)::

    trials/part-*.parquet       one row per trial attempt that ended (ok or failed)
    iterations/part-*.parquet   one row per iteration of those attempts
    frames/part-*.parquet       one row per frame of a tracking trial's attempts (tracking grids only)
    LOCK (local) or LOCK.json (other filesystems)   held by the running launch

Single writer: workers return results as values and only the driver writes. Each write is one
new part file, made visible whole: on a local filesystem it is written under a hidden
``.part-*.partial-<pid>`` name and renamed; on an object store an object appears only once its upload
completes. Readers (pandas, pyarrow, DuckDB on ``*.parquet``) skip the hidden names, so results
are readable while a grid runs. A trial that appears more than once (a retried failure, or a
crash between a write and the driver's bookkeeping) is deduplicated on read: per trial_id the
last ``ok`` attempt wins, else the last attempt.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import threading
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from orchestrator.locations import is_local, open_location, published, read_file
from orchestrator.records import FRAMES_SCHEMA, ITERATIONS_SCHEMA, TRIALS_SCHEMA

TABLES = {"trials": TRIALS_SCHEMA, "iterations": ITERATIONS_SCHEMA, "frames": FRAMES_SCHEMA}
# Columns every part file of a table has had from the start (later ones may be absent from old parts).
REQUIRED = {"trials": ("trial_id", "dataset", "sampler", "mode", "status", "attempt_id", "finished_at"),
            "iterations": ("trial_id", "iteration", "attempt_id"), "frames": ("trial_id", "frame", "attempt_id")}
DETAIL_TABLES = ("iterations", "frames")  # rows of a trials row's attempt, written before it


def check_schema(found: pa.Schema, table: str) -> None:
    """ValueError unless a part file's schema is one its table has had: every column a column of
    ``TABLES[table]`` with its type, the ``REQUIRED`` ones present. Parquet's page checksums do not
    cover the footer: a flipped bit in a column name would otherwise read as a column of nulls."""
    expected = TABLES[table]
    for column in found:
        at = expected.get_field_index(column.name)
        if at < 0:
            raise ValueError(f"footer: column {column.name!r} is not one of the {table} table's (a damaged footer?)")
        if not column.type.equals(expected.field(at).type):
            raise ValueError(f"footer: column {column.name!r} is {column.type}, not {expected.field(at).type}")
    missing = [name for name in REQUIRED[table] if found.get_field_index(name) < 0]
    if missing:
        raise ValueError(f"footer: no column {missing[0]!r} (a damaged footer?)")


class LaunchLocked(RuntimeError):
    """Another launch holds the results location."""


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


class ResultStore:
    """The trials and iterations tables under one results location."""

    def __init__(self, location: str | Path):
        self.location = str(location)
        self.fs, self.root = open_location(location)
        self._sequence = 0
        self.unreadable: dict[str, str] = {}  # part files read() skipped -> why

    @property
    def canonical(self) -> str:
        """The location as one string per place (an absolute path locally; the URI otherwise)."""
        return self.root if is_local(self.fs) and "://" not in self.location else self.location

    def path(self, *parts: str) -> str:
        return "/".join([self.root.rstrip("/"), *parts])

    def makedirs(self) -> None:
        for table in TABLES:
            self.fs.create_dir(self.path(table), recursive=True)

    def check_writable(self) -> None:
        """Make the tables' folders and write (then delete) a 64 KiB file at the top and in each
        table's folder (a full disk fails it, as a top folder that cannot be written where
        ``trials/`` can); OSError says why not."""
        self.makedirs()
        for folder in ((), *((table,) for table in TABLES)):
            probe = self.path(*folder, f".write-test-{uuid.uuid4().hex}")
            try:
                with self.fs.open_output_stream(probe) as stream:
                    stream.write(bytes(65536))
            finally:
                if self.fs.get_file_info(probe).type != pafs.FileType.NotFound:
                    self.fs.delete_file(probe)

    def write_text(self, name: str, text: str) -> None:
        """Write the file ``name`` at the top of the location so that it appears whole; locally a
        symbolic link there is replaced, never followed (its target is left alone)."""
        with published(self.fs, self.path(name)) as target:
            if not is_local(self.fs):
                with self.fs.open_output_stream(target) as stream:
                    stream.write(text.encode())
                return
            fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
            with os.fdopen(fd, "wb") as stream:
                stream.write(text.encode())

    def write(self, trial_rows: list[dict], iteration_rows: list[dict], frame_rows: list[dict] = ()) -> None:
        """Append one part file per table: iterations and frames (where there are any) first, so
        that a visible trial has its iterations and frames."""
        if not trial_rows:
            return
        self._sequence += 1
        name = f"part-{utc_now():%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:8]}-{self._sequence:06d}.parquet"
        if frame_rows:
            self._write_table("frames", name, list(frame_rows))
        self._write_table("iterations", name, iteration_rows)
        self._write_table("trials", name, trial_rows)

    def _write_table(self, table: str, name: str, rows: list[dict]) -> None:
        data = pa.Table.from_pylist(rows, schema=TABLES[table])
        with published(self.fs, self.path(table, name)) as target:
            pq.write_table(data, target, filesystem=self.fs, write_page_checksum=True)  # read() verifies them

    def parts(self, table: str) -> list[str]:
        """The part files of a table (hidden partial files and any other file left out)."""
        infos = self.fs.get_file_info(pafs.FileSelector(self.path(table), allow_not_found=True))
        return sorted(info.path for info in infos if info.type == pafs.FileType.File
                      and info.base_name.endswith(".parquet") and not info.base_name.startswith((".", "_")))

    def read(self, table: str) -> pa.Table:
        """Every row of a table as written (duplicates included); empty if nothing is written yet.
        A part file that cannot be read whole (truncated, empty, a page checksum that does not
        match, a footer whose columns are not the table's: ``check_schema``) is skipped and
        recorded in ``unreadable``."""
        tables = []
        for part in self.parts(table):
            try:
                check_schema(pq.read_schema(part, filesystem=self.fs), table)
                tables.append(pq.read_table(part, filesystem=self.fs, schema=TABLES[table],
                                            page_checksum_verification=True))
            except (pa.ArrowException, OSError, ValueError) as error:
                self.unreadable[part] = f"{type(error).__name__}: {error}".splitlines()[0][:300]
        return pa.concat_tables(tables) if tables else TABLES[table].empty_table()

    def quarantine(self) -> list[str]:
        """Move every unreadable part file, with the part of the same name in the other table, to
        ``quarantine/<table>/`` (never deleted, never over an earlier file there), so that their
        trials count as not run; so too what a write cut short left: hidden partial files, and
        iterations and frames parts with no trials part (``write`` makes the trials part last). Only the holder of the results
        lock calls this. Returns one line per file set aside: path and why."""
        self.unreadable.clear()
        for table in TABLES:
            self.read(table)
        found, self.unreadable = self.unreadable, {}
        trial_names = {path.rsplit("/", 1)[-1] for path in self.parts("trials")}
        found.update({path: "no trials part of the same name (a write cut short)" for table in DETAIL_TABLES
                      for path in self.parts(table) if path.rsplit("/", 1)[-1] not in trial_names})
        for name in sorted({path.rsplit("/", 1)[-1] for path in found}):
            self._set_aside(name)
        for path in self.partial_files():
            found[path] = "a hidden partial file (a write cut short)"
            self._set_aside(path.rsplit("/", 1)[-1], tables=(path.rsplit("/", 2)[-2],))
        return [f"{path}: {why}" for path, why in sorted(found.items())]

    def _set_aside(self, name: str, tables=tuple(TABLES)) -> None:
        """Move ``<table>/name`` of each table that has it to ``quarantine/<table>/``, under a new
        name where that one is taken there (the same for every table)."""
        sources = [t for t in tables if self.fs.get_file_info(self.path(t, name)).type == pafs.FileType.File]
        taken = any(self.fs.get_file_info(self.path("quarantine", t, name)).type != pafs.FileType.NotFound
                    for t in sources)
        kept = f"{name}.{utc_now():%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:8]}" if taken else name
        for table in sources:
            self.fs.create_dir(self.path("quarantine", table), recursive=True)
            self.fs.move(self.path(table, name), self.path("quarantine", table, kept))

    def partial_files(self) -> list[str]:
        """Hidden ``.part-*.partial-<pid>`` files in the tables' folders (a writer killed mid-write)."""
        found = []
        for table in TABLES:
            infos = self.fs.get_file_info(pafs.FileSelector(self.path(table), allow_not_found=True))
            found += [info.path for info in infos if info.type == pafs.FileType.File
                      and info.base_name.startswith(".part-") and ".partial-" in info.base_name]
        return sorted(found)

    def trials(self):
        """The trials table as a DataFrame, one row per trial_id (last ok attempt, else last)."""
        return latest_attempts(self.read("trials").to_pandas())

    def iterations(self):
        """The iterations of the attempts that ``trials()`` keeps."""
        return self.of_kept_attempts("iterations")

    def frames(self):
        """The frames of the attempts that ``trials()`` keeps (a tracking grid's; else empty)."""
        return self.of_kept_attempts("frames")

    def of_kept_attempts(self, table: str):
        kept = set(self.trials()["attempt_id"])
        frame = self.read(table).to_pandas()
        return frame[frame["attempt_id"].isin(kept)].reset_index(drop=True)

    def finished_ids(self, retry_failed: bool = False) -> set[str]:
        """trial_ids a relaunch skips: ok ones, and failed ones unless they are to be retried."""
        frame = self.trials()
        if retry_failed:
            frame = frame[frame["status"] == "ok"]
        return set(frame["trial_id"])

    def lock(self, launch_id: str) -> "LocalLock | HeartbeatLock":
        if is_local(self.fs):
            return LocalLock(Path(self.path("LOCK")), launch_id, self.location)
        return HeartbeatLock(self.fs, self.path("LOCK.json"), launch_id, self.location)


def latest_attempts(frame):
    """Per trial_id the last ok row, else the last row (rows ordered by finished_at)."""
    if frame.empty:
        return frame
    frame = frame.assign(_ok=frame["status"] == "ok").sort_values(["_ok", "finished_at"], kind="stable")
    return frame.drop_duplicates("trial_id", keep="last").drop(columns="_ok").sort_index().reset_index(drop=True)


def owner_record(launch_id: str) -> dict:
    return {"host": socket.gethostname(), "pid": os.getpid(), "launch_id": launch_id,
            "started": utc_now().isoformat(timespec="seconds"), "heartbeat": time.time()}


def read_owner(text: str | bytes) -> dict:
    """The owner record of a lock; empty while its holder is still writing it."""
    try:
        return json.loads(text or "{}")
    except json.JSONDecodeError:
        return {}


def locked_message(where: str, owner: dict) -> str:
    who = ", ".join(f"{k} {owner[k]}" for k in ("host", "pid", "launch_id", "started") if k in owner)
    return (f"results location {where} is in use by another launch ({who or 'owner unknown'}); "
            "only one launch may write a results location at a time: wait for it to end or stop it")


class LocalLock:
    """An exclusive flock on ``LOCK`` in a local (or NFS-mounted) results directory.

    The kernel releases it when the holder exits, however it exits (SIGKILL included).
    """

    def __init__(self, path: Path, launch_id: str, where: str):
        self.path, self.launch_id, self.where, self._fd = path, launch_id, where, None

    def __enter__(self):
        """The lock, or LaunchLocked naming its holder, or OSError (the lock file cannot be made or
        written: a folder at its name, a symbolic link (never followed), a full disk...)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as error:
            if error.errno == errno.ELOOP:
                raise OSError(error.errno, "the launch lock is a symbolic link, never followed: remove it",
                              str(self.path)) from None
            raise
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = read_owner(os.read(fd, 65536))
            os.close(fd)
            raise LaunchLocked(locked_message(self.where, owner)) from None
        try:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(owner_record(self.launch_id)).encode())
        except OSError:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def __exit__(self, *exc):
        os.close(self._fd)  # closing the descriptor releases the flock
        self._fd = None


class HeartbeatLock:
    """A lock object for filesystems without flock (object stores).

    ``LOCK.json`` holds the driver's host, pid, launch id and a heartbeat the driver refreshes
    every ``interval`` seconds; a launch that finds a heartbeat younger than ``stale`` seconds
    refuses to start. Object stores offer pyarrow no conditional write, so two launches started
    within the same second could both pass: the design is one driver per results location, and
    this lock catches the mistake of a second one, not a race between two started at once.
    """

    def __init__(self, fs: pafs.FileSystem, path: str, launch_id: str, where: str,
                 interval: float = 10.0, stale: float = 60.0):
        self.fs, self.path, self.launch_id, self.where = fs, path, launch_id, where
        self.interval, self.stale = interval, stale
        self._stop = threading.Event()
        self._thread = None

    def read(self) -> dict | None:
        data = read_file(self.fs, self.path, missing_ok=True)
        return None if data is None else read_owner(data)

    def _write(self, record: dict) -> None:
        with self.fs.open_output_stream(self.path) as stream:
            stream.write(json.dumps(record).encode())

    def __enter__(self):
        owner = self.read()
        if owner and time.time() - owner.get("heartbeat", 0) < self.stale:
            raise LaunchLocked(locked_message(self.where, owner))
        self.fs.create_dir(self.path.rsplit("/", 1)[0], recursive=True)
        record = owner_record(self.launch_id)
        self._write(record)
        if (self.read() or {}).get("launch_id") != self.launch_id:
            raise LaunchLocked(locked_message(self.where, self.read() or {}))
        self._thread = threading.Thread(target=self._beat, args=(record,), daemon=True, name="lock-heartbeat")
        self._thread.start()
        return self

    def _beat(self, record: dict) -> None:
        while not self._stop.wait(self.interval):
            self._write({**record, "heartbeat": time.time()})

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        if (self.read() or {}).get("launch_id") == self.launch_id:
            self.fs.delete_file(self.path)
