"""A compact, committable copy of a results location: one Parquet file per table, and grid.yaml.

    python -m orchestrator.snapshot results/reproduction reproduction/results

A running grid writes many small part files; the snapshot holds the same rows (every attempt, so
readers deduplicate it exactly as they do the original) in ``trials/part-snapshot.parquet`` and
``iterations/part-snapshot.parquet``. MLflow's database and the launch lock are left out.
``orchestrator.aggregate`` reads a snapshot like any results location.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import pyarrow.parquet as pq

from orchestrator.storage import TABLES, ResultStore


def snapshot(source: str, target: Path) -> dict[str, int]:
    """Write ``source``'s tables into ``target`` (replacing an earlier snapshot there); returns
    the rows per table."""
    store = ResultStore(source)
    written = {}
    for table in TABLES:
        rows = store.read(table).sort_by([("trial_id", "ascending"), ("attempt_id", "ascending")] +
                                         ([("iteration", "ascending")] if table == "iterations" else []))
        folder = target / table
        staging = target / f".{table}.new"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        pq.write_table(rows, staging / "part-snapshot.parquet", compression="zstd")
        shutil.rmtree(folder, ignore_errors=True)
        staging.rename(folder)
        written[table] = rows.num_rows
    grid = Path(store.path("grid.yaml"))
    if grid.is_file():
        shutil.copyfile(grid, target / "grid.yaml")
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m orchestrator.snapshot", description=__doc__.split("\n")[0])
    parser.add_argument("source", help="results location (a local path or URI)")
    parser.add_argument("target", help="local folder for the snapshot")
    args = parser.parse_args(argv)
    target = Path(args.target)
    if target.resolve() == Path(ResultStore(args.source).root).resolve():
        print("error: the snapshot must go to another folder than its source", file=sys.stderr)
        return 2
    written = snapshot(args.source, target)
    print(", ".join(f"{table}: {n} rows" for table, n in written.items()) + f" -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
