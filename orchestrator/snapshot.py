"""A compact, committable copy of a results location: one Parquet file per table, and grid.yaml.

    python -m orchestrator.snapshot results/reproduction [results/reproduction_fern ...] reproduction/results \
        [--grid experiments/reproduction.yaml [--set n_poses=[5,25,45] ...]]

A running grid writes many small part files; the snapshot holds the same rows (every attempt, so
readers deduplicate it exactly as they do the original) in ``trials/part-snapshot.parquet`` and
``iterations/part-snapshot.parquet``, from one results location or several (parts of one grid
launched into different locations). grid.yaml is the first location's; with ``--grid`` (and its
``--set`` overrides, as the launch takes them) it is that grid, and the snapshot holds only that
grid's trials (by trial id); ``--complete-cells`` keeps only the cells in which every sampler and
mode has finished, so that its report compares samplers on the same cells.
MLflow's database and the launch lock are left out.
``orchestrator.aggregate`` reads a snapshot like any results location.

The target is an empty or new folder, or an earlier snapshot (its tables hold only
``part-snapshot.parquet``, and no launch lock): a results location there is refused (exit 2), a
locked one too (exit 4). The new snapshot is built beside the target (with the earlier snapshot's
other entries, e.g. ``likelihood/``, copied in) and swapped in whole, so a reader or a crash sees the
old snapshot or the new one, never the tables of one with those of another. A source's part file
that cannot be read is named on stderr and in the snapshot's ``snapshot.json``, and the report of
the snapshot names it.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import yaml

from nerfloc_core.files import atomic_path
from nerfloc_core.logs import log as logger, setup
from orchestrator.cli import snapshot_parser
from orchestrator.grid import SAMPLER_SETTING_NAMES, GridError, TrialSpec, expand, load_grid
from orchestrator.locations import read_file
from orchestrator.storage import TABLES, LaunchLocked, ResultStore

PART = "part-snapshot.parquet"
INFO = "snapshot.json"  # sources, rows per table, the sources' unreadable part files
ORDER = {"iterations": "iteration", "frames": "frame"}  # the rows of one attempt, in this column's order
OWN = (*TABLES, "grid.yaml", INFO)  # what a snapshot writes; any other entry of the target is kept


class NotASnapshot(ValueError):
    """The target holds something a snapshot must not replace (a results location)."""


def check_target(target: Path) -> None:
    """NotASnapshot unless ``target`` is missing, empty, or an earlier snapshot."""
    if not target.exists():
        return
    if not target.is_dir():
        raise NotASnapshot(f"{target} is a file, not a folder")
    foreign = [entry for table in TABLES if (target / table).is_dir()
               for entry in sorted(p.name for p in (target / table).iterdir()) if entry != PART]
    marks = [name for name in ("LOCK", "LOCK.json", "mlflow.db") if (target / name).exists()]
    if foreign or marks:
        raise NotASnapshot(f"{target} is a results location, not an earlier snapshot (it holds "
                           f"{', '.join(marks + foreign[:3])}{' ...' if len(foreign) > 3 else ''}): "
                           "a snapshot replaces its target's tables; choose a new or empty folder")


def snapshot(sources: list[str], target: Path, grid_text: str | None = None,
             trial_ids: set[str] | None = None) -> tuple[dict[str, int], dict[str, str]]:
    """Write the tables of ``sources`` into ``target`` (replacing an earlier snapshot there, in one
    step), with ``grid_text`` (default: the first source's grid.yaml), only the rows of
    ``trial_ids`` if given; returns (rows per table, the sources' unreadable part files -> why).
    NotASnapshot where ``target`` is a results location."""
    target = Path(target).resolve()
    check_target(target)
    stores = [ResultStore(source) for source in sources]
    if grid_text is None:
        grid = read_file(stores[0].fs, stores[0].path("grid.yaml"), missing_ok=True)
        grid_text = None if grid is None else grid.decode(errors="replace")
    with atomic_path(target) as staging:
        written = write_tables(stores, staging, trial_ids)
        unreadable = {path: why for store in stores for path, why in store.unreadable.items()}
        if grid_text is not None:
            (staging / "grid.yaml").write_text(grid_text)
        info = {"sources": [s.canonical for s in stores], "rows": written, "unreadable": unreadable}
        (staging / INFO).write_text(json.dumps(info, indent=1) + "\n")
        for entry in sorted(target.iterdir()) if target.is_dir() else []:
            if entry.name not in OWN:  # e.g. likelihood/ put beside an earlier snapshot
                if entry.is_dir() and not entry.is_symlink():
                    shutil.copytree(entry, staging / entry.name, symlinks=True)
                else:
                    shutil.copy2(entry, staging / entry.name, follow_symlinks=False)
    return written, unreadable


def write_tables(stores: list[ResultStore], folder: Path, trial_ids: set[str] | None) -> dict[str, int]:
    """Each table of ``stores`` as ``folder/<table>/part-snapshot.parquet``; rows per table (no
    frames table where there are no frames: a grid that tracks nothing)."""
    written = {}
    for table in TABLES:
        rows = pa.concat_tables(attempts_once([store.read(table) for store in stores]))
        if trial_ids is not None:
            rows = rows.filter(pc.is_in(rows["trial_id"], pa.array(sorted(trial_ids), type=pa.string())))
        if table == "frames" and not rows.num_rows:
            continue
        rows = rows.sort_by([("trial_id", "ascending"), ("attempt_id", "ascending")] +
                            ([(ORDER[table], "ascending")] if table in ORDER else []))
        (folder / table).mkdir(parents=True)
        pq.write_table(rows, folder / table / PART, compression="zstd")
        written[table] = rows.num_rows
    return written


def attempts_once(tables: list[pa.Table]) -> list[pa.Table]:
    """Each source's rows of one table less the attempts an earlier source holds already (a
    location copied from another, or a snapshot given with its sources): every attempt once."""
    seen, kept = pa.array([], pa.string()), []
    for rows in tables:
        if len(seen):
            rows = rows.filter(pc.invert(pc.is_in(rows["attempt_id"], seen)))
        kept.append(rows)
        seen = pa.concat_arrays([seen, pc.unique(rows["attempt_id"]).cast(pa.string())])
    return kept


def complete_cells(trials: list[TrialSpec], ok: set[str]) -> list[TrialSpec]:
    """The ``trials`` of the cells whose every trial is in ``ok``; a cell is a dataset and the
    trial settings other than sampler, mode and the samplers' own settings."""
    own = {"sampler", "mode", *SAMPLER_SETTING_NAMES}

    def cell(trial: TrialSpec) -> tuple:
        settings = {**trial.params, **({} if trial.sequence is None else {"sequence": trial.sequence})}
        return trial.dataset.name, tuple(sorted((k, str(v)) for k, v in settings.items() if k not in own))

    cells: dict[tuple, list[TrialSpec]] = {}
    for trial in trials:
        cells.setdefault(cell(trial), []).append(trial)
    return [t for group in cells.values() if all(t.trial_id in ok for t in group) for t in group]


def main(argv: list[str] | None = None) -> int:
    args = snapshot_parser().parse_args(argv)
    setup(args)
    if args.complete_cells and not args.grid:
        logger.error("error: --complete-cells needs --grid (the grid says which samplers and modes a cell has)")
        return 2
    target = Path(args.target)
    if any(target.resolve() == Path(ResultStore(s).root).resolve() for s in args.sources):
        logger.error("error: the snapshot must go to another folder than its sources")
        return 2
    grid_text, trial_ids = None, None
    if args.grid:
        try:
            grid = load_grid(args.grid, args.set)
        except GridError as error:
            logger.error(f"error: {error}")
            return 2
        trials = expand(grid)
        if args.complete_cells:
            ok = set().union(*(ResultStore(s).finished_ids(retry_failed=True) for s in args.sources))
            trials = complete_cells(trials, ok)
        grid_text, trial_ids = yaml.safe_dump(grid.model_dump(), sort_keys=False), {t.trial_id for t in trials}
    try:
        refuse_a_held_lock(target)
        written, unreadable = snapshot(args.sources, target, grid_text, trial_ids)
    except NotASnapshot as error:
        logger.error(f"error: {error}")
        return 2
    except LaunchLocked as error:
        logger.error(f"error: {error}")
        return 4
    for path, why in sorted(unreadable.items()):
        logger.warning(f"warning: unreadable part file left out of the snapshot (named in {INFO}): {path}: {why}")
    logger.info(", ".join(f"{table}: {n} rows" for table, n in written.items()) + f" -> {target}")
    return 0


def refuse_a_held_lock(target: Path) -> None:
    """LaunchLocked, naming the holder, where a launch holds ``target``'s lock."""
    import fcntl
    import os

    from orchestrator.storage import locked_message, read_owner

    try:
        fd = os.open(target / "LOCK", os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return  # no lock file (or not one to open): check_target decides
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        raise LaunchLocked(locked_message(str(target), read_owner(os.read(fd, 4096)))) from None
    finally:
        os.close(fd)


if __name__ == "__main__":
    sys.exit(main())
