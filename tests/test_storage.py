"""Parquet results: atomic part files, dedup on read, readers while writing, launch locks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pandas as pd
import pyarrow.dataset as ds
import pytest

from orchestrator.locations import open_location
from orchestrator.storage import HeartbeatLock, LaunchLocked, ResultStore, utc_now


def row(trial_id: str, status: str = "ok", **values) -> dict:
    return {"trial_id": trial_id, "status": status, "attempt_id": uuid.uuid4().hex, "finished_at": utc_now(),
            "error_pct": 1.0, **values}


@pytest.fixture(params=["path", "file-uri", "fsspec-memory-uri"])
def store(request, tmp_path):
    location = {"path": str(tmp_path / "results"), "file-uri": f"file://{tmp_path}/results",
                "fsspec-memory-uri": f"memory://nerfloc-test-{uuid.uuid4().hex}/results"}[request.param]
    store = ResultStore(location)
    store.makedirs()
    return store


def test_empty_store_reads_as_empty_tables(store):
    assert store.trials().empty and store.iterations().empty and store.finished_ids() == set()


def test_last_ok_attempt_wins_and_its_iterations_are_kept(store):
    failed, ok, duplicate = row("a", "failed", error_message="boom"), row("a"), row("a", error_pct=2.0)
    store.write([failed], [])
    store.write([ok], [{"trial_id": "a", "iteration": 1, "attempt_id": ok["attempt_id"]}])
    store.write([row("b", "failed")], [])
    store.write([duplicate], [{"trial_id": "a", "iteration": 1, "attempt_id": duplicate["attempt_id"]}])
    trials = store.trials().set_index("trial_id")
    assert len(store.read("trials")) == 4 and sorted(trials.index) == ["a", "b"]
    assert trials.loc["a", "attempt_id"] == duplicate["attempt_id"] and trials.loc["b", "status"] == "failed"
    assert list(store.iterations()["attempt_id"]) == [duplicate["attempt_id"]]
    assert store.finished_ids() == {"a", "b"} and store.finished_ids(retry_failed=True) == {"a"}


def test_partial_files_are_invisible_to_readers(tmp_path):
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    store.write([row("a")], [])
    (tmp_path / "results" / "trials" / ".part-crashed.parquet.partial").write_bytes(b"PAR1 half a file")
    assert list(store.trials()["trial_id"]) == ["a"]
    assert list(pd.read_parquet(tmp_path / "results" / "trials")["trial_id"]) == ["a"]
    assert ds.dataset(tmp_path / "results" / "trials").to_table().num_rows == 1
    assert len(list((tmp_path / "results" / "trials").glob("*.parquet"))) == 1  # what DuckDB's glob reads


def test_a_second_lock_on_the_same_results_is_refused_and_names_the_holder(store):
    with store.lock("first"):
        with pytest.raises(LaunchLocked, match="in use by another launch.*launch_id first"):
            with store.lock("second"):
                pass
    with store.lock("third"):  # released on exit
        pass


HOLD_LOCK = """
import sys, time
from orchestrator.storage import ResultStore
with ResultStore(sys.argv[1]).lock("holder"):
    print("locked", flush=True)
    time.sleep(60)
"""


def test_flock_is_held_across_processes_and_freed_by_sigkill(tmp_path):
    location = str(tmp_path / "results")
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, location], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(LaunchLocked, match=f"pid {holder.pid}"):
            with ResultStore(location).lock("mine"):
                pass
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(10)
    with ResultStore(location).lock("mine"):  # the kernel released the dead holder's lock
        pass


def test_heartbeat_lock_refuses_a_live_holder_and_takes_over_a_stale_one():
    fs, path = open_location(f"memory://nerfloc-lock-{uuid.uuid4().hex}/results/LOCK.json")
    first = HeartbeatLock(fs, path, "first", "here", interval=0.1, stale=1.0)
    with first:
        time.sleep(0.3)
        assert time.time() - first.read()["heartbeat"] < 0.3  # refreshed while held
        with pytest.raises(LaunchLocked, match="launch_id first"):
            with HeartbeatLock(fs, path, "second", "here"):
                pass
    assert first.read() is None  # released
    with fs.open_output_stream(path) as stream:  # a driver that died without releasing
        stream.write(json.dumps({"launch_id": "dead", "heartbeat": time.time() - 5}).encode())
    with HeartbeatLock(fs, path, "third", "here", stale=1.0) as third:
        assert third.read()["launch_id"] == "third"


def test_unreadable_parts_are_skipped_named_and_set_aside_with_their_twin(tmp_path):
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    for trial_id in ("cut", "fine", "cut-iterations"):
        attempt = row(trial_id)
        store.write([attempt], [{"trial_id": trial_id, "iteration": 1, "attempt_id": attempt["attempt_id"]}])
    results = tmp_path / "results"
    name = {pd.read_parquet(part)["trial_id"][0]: part.name for part in (results / "trials").glob("*.parquet")}
    for path in (results / "trials" / name["cut"], results / "iterations" / name["cut-iterations"]):
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # truncated
    (results / "trials" / "part-empty.parquet").write_bytes(b"")
    (results / "trials" / "notes.txt").write_text("not a part")

    assert sorted(store.trials()["trial_id"]) == ["cut-iterations", "fine"]  # a reader skips what it cannot read
    assert sorted(store.unreadable) == [str(results / "trials" / n) for n in sorted(["part-empty.parquet", name["cut"]])]

    found = store.quarantine()  # what a launch does first
    assert len(found) == 3 and all(":" in line for line in found)
    assert store.finished_ids() == {"fine"}  # the others run again
    assert sorted(p.name for p in (results / "quarantine" / "trials").iterdir()) == \
        sorted(["part-empty.parquet", name["cut"], name["cut-iterations"]])
    assert sorted(p.name for p in (results / "quarantine" / "iterations").iterdir()) == \
        sorted([name["cut"], name["cut-iterations"]])
    assert (results / "trials" / "notes.txt").read_text() == "not a part" and store.quarantine() == []


def test_a_flipped_bit_in_a_data_page_is_detected(tmp_path):
    import struct

    store = ResultStore(tmp_path / "results")
    store.makedirs()
    store.write([row("a", error_pct=1.2345678901)], [])
    [part] = (tmp_path / "results" / "trials").glob("*.parquet")
    data = bytearray(part.read_bytes())
    at = data.find(struct.pack("<d", 1.2345678901))
    assert at > 0  # the value as stored in its data page
    data[at] ^= 1  # its lowest mantissa bit: a plausible value, 1.2345678901000002
    part.write_bytes(bytes(data))
    assert store.trials().empty and "checksum" in store.unreadable[str(part)].lower()


@pytest.mark.parametrize("column", ["error_pct", "sampler", "trial_id"])
def test_a_flipped_bit_in_a_footer_column_name_makes_the_part_unreadable_and_quarantined(tmp_path, column):
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    for trial_id in ("flipped", "fine"):
        attempt = row(trial_id, sampler="rand", dataset="lego", mode="pixel")
        store.write([attempt], [{"trial_id": trial_id, "iteration": 1, "attempt_id": attempt["attempt_id"]}])
    parts = {pd.read_parquet(p)["trial_id"][0]: p for p in (tmp_path / "results" / "trials").glob("*.parquet")}
    part = parts["flipped"]
    data = bytearray(part.read_bytes())
    footer = len(data) - 8 - int.from_bytes(data[-8:-4], "little")
    at = data.find(bytes([len(column)]) + column.encode(), footer)  # its schema name (no page checksum covers it)
    data[at + 1] ^= 1
    part.write_bytes(bytes(data))
    assert list(store.trials()["trial_id"]) == ["fine"]
    assert "footer" in store.unreadable[str(part)]
    assert len(store.quarantine()) == 1 and store.finished_ids() == {"fine"}  # its trial runs again
    assert (tmp_path / "results" / "quarantine" / "trials" / part.name).exists()


def test_a_part_written_before_a_column_existed_still_reads(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from orchestrator.storage import TABLES

    store = ResultStore(tmp_path / "results")
    store.makedirs()
    old = TABLES["trials"].remove(TABLES["trials"].get_field_index("resampler"))
    pq.write_table(pa.Table.from_pylist([row("old", sampler="rand", dataset="lego", mode="pixel")], schema=old),
                   tmp_path / "results" / "trials" / "part-old.parquet")
    assert list(store.trials()["trial_id"]) == ["old"] and not store.unreadable


def test_quarantine_never_overwrites_an_earlier_file_of_the_same_name(tmp_path):
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    for content in (b"first garbage", b"second garbage"):
        (tmp_path / "results" / "trials" / "part-x.parquet").write_bytes(content)
        assert len(store.quarantine()) == 1
    kept = sorted(p.read_bytes() for p in (tmp_path / "results" / "quarantine" / "trials").iterdir())
    assert kept == [b"first garbage", b"second garbage"]


def test_what_a_killed_write_left_is_set_aside_at_the_next_start(tmp_path):
    store = ResultStore(tmp_path / "results")
    store.makedirs()
    attempt = row("whole")
    store.write([attempt], [{"trial_id": "whole", "iteration": 1, "attempt_id": attempt["attempt_id"]}])
    store.write([row("cut")], [{"trial_id": "cut", "iteration": 1, "attempt_id": "a"}])
    results = tmp_path / "results"
    [cut] = [p for p in (results / "trials").glob("*.parquet") if pd.read_parquet(p)["trial_id"][0] == "cut"]
    cut.rename(cut.with_name(f".{cut.name}.partial-12345"))  # killed while writing its trials part
    found = store.quarantine()
    assert len(found) == 2 and all("cut short" in line for line in found)
    assert sorted(p.name for p in (results / "quarantine" / "iterations").iterdir()) == [cut.name]
    assert [p.name for p in (results / "quarantine" / "trials").iterdir()] == [f".{cut.name}.partial-12345"]
    assert [p.name for p in (results / "trials").iterdir()] == [p.name for p in (results / "iterations").iterdir()]
    assert store.finished_ids() == {"whole"} and store.quarantine() == []
