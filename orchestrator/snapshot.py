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
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import yaml

from nerfloc_core.files import atomic_path
from orchestrator.grid import SAMPLER_SETTING_NAMES, GridError, TrialSpec, expand, load_grid
from orchestrator.storage import TABLES, ResultStore, read_file


def snapshot(sources: list[str], target: Path, grid_text: str | None = None,
             trial_ids: set[str] | None = None) -> dict[str, int]:
    """Write the tables of ``sources`` into ``target`` (replacing an earlier snapshot there), with
    ``grid_text`` (default: the first source's grid.yaml), only the rows of ``trial_ids`` if
    given; returns the rows per table."""
    stores = [ResultStore(source) for source in sources]
    written = {}
    for table in TABLES:
        rows = pa.concat_tables([store.read(table) for store in stores])
        if trial_ids is not None:
            rows = rows.filter(pc.is_in(rows["trial_id"], pa.array(sorted(trial_ids))))
        rows = rows.sort_by([("trial_id", "ascending"), ("attempt_id", "ascending")] +
                            ([("iteration", "ascending")] if table == "iterations" else []))
        with atomic_path(target / table) as staging:
            staging.mkdir()
            pq.write_table(rows, staging / "part-snapshot.parquet", compression="zstd")
        written[table] = rows.num_rows
    if grid_text is None:
        grid = read_file(stores[0].fs, stores[0].path("grid.yaml"), missing_ok=True)
        grid_text = None if grid is None else grid.decode()
    if grid_text is not None:
        (target / "grid.yaml").write_text(grid_text)
    return written


def complete_cells(trials: list[TrialSpec], ok: set[str]) -> list[TrialSpec]:
    """The ``trials`` of the cells whose every trial is in ``ok``; a cell is a dataset and the
    trial settings other than sampler, mode and the samplers' own settings."""
    own = {"sampler", "mode", *SAMPLER_SETTING_NAMES}

    def cell(trial: TrialSpec) -> tuple:
        return trial.dataset.name, tuple(sorted((k, str(v)) for k, v in trial.params.items() if k not in own))

    cells: dict[tuple, list[TrialSpec]] = {}
    for trial in trials:
        cells.setdefault(cell(trial), []).append(trial)
    return [t for group in cells.values() if all(t.trial_id in ok for t in group) for t in group]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m orchestrator.snapshot", description=__doc__.split("\n")[0])
    parser.add_argument("sources", nargs="+", help="results locations (local paths or URIs)")
    parser.add_argument("target", help="local folder for the snapshot")
    parser.add_argument("--grid", help="keep only this grid's trials and store it as grid.yaml (default: every "
                        "row, the first source's grid.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override of --grid's settings")
    parser.add_argument("--complete-cells", action="store_true", help="with --grid: keep only the cells (a dataset, "
                        "N_poses, N_pixels, N_pts, seed) in which every sampler and mode of the grid has finished ok")
    args = parser.parse_args(argv)
    if args.complete_cells and not args.grid:
        print("error: --complete-cells needs --grid (the grid says which samplers and modes a cell has)", file=sys.stderr)
        return 2
    target = Path(args.target)
    if any(target.resolve() == Path(ResultStore(s).root).resolve() for s in args.sources):
        print("error: the snapshot must go to another folder than its sources", file=sys.stderr)
        return 2
    grid_text, trial_ids = None, None
    if args.grid:
        try:
            grid = load_grid(args.grid, args.set)
        except GridError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        trials = expand(grid)
        if args.complete_cells:
            ok = set().union(*(ResultStore(s).finished_ids(retry_failed=True) for s in args.sources))
            trials = complete_cells(trials, ok)
        grid_text, trial_ids = yaml.safe_dump(grid.model_dump(), sort_keys=False), {t.trial_id for t in trials}
    written = snapshot(args.sources, target, grid_text, trial_ids)
    print(", ".join(f"{table}: {n} rows" for table, n in written.items()) + f" -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
