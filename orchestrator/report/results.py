"""Reading a results location (ARCHITECTURE.md "Results layout") for the report.

What counts as data: per trial_id the last `ok` attempt (`orchestrator.storage` decides which);
failed attempts never count, and a trial with no `ok` attempt is reported as failed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import pyarrow.fs as pafs
from orchestrator.locations import local_path, read_file
from orchestrator.storage import ResultStore

KEY_COLUMNS = ("trial_id", "dataset", "sampler", "mode", "status")  # a row without one cannot be placed in a table


class NotResults(ValueError):
    """A location that is not a results location (missing, a file, no trials/ or grid.yaml)."""


@dataclass
class Results:
    location: str
    trials: pd.DataFrame  # one row per trial: its last ok attempt
    iterations: pd.DataFrame  # one row per (trial, iteration) of those attempts
    failed: pd.DataFrame  # the last attempt of each trial with no ok attempt
    likelihood: pd.DataFrame  # the likelihood study's rows (likelihood/*.csv), with `source`
    grid_text: str | None  # the launched grid (grid.yaml), if present
    unreadable: dict[str, str] = field(default_factory=dict)  # part files skipped -> why
    warnings: list[str] = field(default_factory=list)  # what else was left out, one line each
    frames: pd.DataFrame = field(default_factory=pd.DataFrame)  # one row per (tracking trial, frame) of those attempts


def read_results(location: str | Path) -> Results:
    store = ResultStore(location)
    check_location(store)
    warnings = []
    latest = without_null_keys(store.trials(), warnings)
    ok = latest["status"] == "ok"
    trials = latest[ok].reset_index(drop=True)
    iterations = store.iterations()
    iterations = iterations[iterations["trial_id"].isin(trials["trial_id"])]
    frames = store.frames()
    frames = frames[frames["trial_id"].isin(trials["trial_id"])]
    directory = local_path(location)
    return Results(
        location=str(location),
        trials=trials,
        iterations=iterations.sort_values(["trial_id", "iteration"]).reset_index(drop=True),
        failed=latest[~ok].reset_index(drop=True),
        likelihood=read_likelihood(directory / "likelihood") if directory else pd.DataFrame(),
        grid_text=read_text(store, "grid.yaml", warnings),
        unreadable=store.unreadable,
        warnings=warnings + snapshot_left_out(store, warnings),
        frames=frames.sort_values(["trial_id", "frame"]).reset_index(drop=True),
    )


def check_location(store: ResultStore) -> None:
    """NotResults unless the location is a folder with trials/ or grid.yaml (what a launch or a
    snapshot makes): a mistyped path must not give an empty report."""
    info = store.fs.get_file_info(store.root)
    if info.type != pafs.FileType.Directory:
        what = "does not exist" if info.type == pafs.FileType.NotFound else "is not a folder"
        raise NotResults(f"{store.location} {what}: not a results location")
    if all(store.fs.get_file_info(store.path(name)).type == pafs.FileType.NotFound for name in ("trials", "grid.yaml")):
        raise NotResults(f"{store.location} has no trials/ and no grid.yaml: not a results location")


def without_null_keys(trials: pd.DataFrame, warnings: list[str]) -> pd.DataFrame:
    """``trials`` less the rows lacking a key column (a damaged part), each counted in ``warnings``."""
    bad = trials[list(KEY_COLUMNS)].isna().any(axis=1) if len(trials) else pd.Series(dtype=bool)
    if bad.any():
        empty = [c for c in KEY_COLUMNS if trials.loc[bad, c].isna().any()]
        warnings.append(f"{int(bad.sum())} trial row(s) with no {', '.join(empty)} left out (a damaged part file?)")
    return trials[~bad].reset_index(drop=True) if len(trials) else trials


def read_text(store: ResultStore, name: str, warnings: list[str]) -> str | None:
    """A UTF-8 text file at the top of the results location, or None where there is none, or
    where it cannot be read as text (said in ``warnings``)."""
    try:
        data = read_file(store.fs, store.path(name), missing_ok=True)
        return None if data is None else data.decode()
    except (OSError, UnicodeDecodeError) as error:
        warnings.append(f"{name} of the results cannot be read ({type(error).__name__}: {error}): "
                        "the report goes without the launched grid")
        return None


def snapshot_left_out(store: ResultStore, warnings: list[str]) -> list[str]:
    """The part files a snapshot (``orchestrator.snapshot``'s ``snapshot.json``) could not read in its sources."""
    text = read_text(store, "snapshot.json", warnings)
    try:
        left_out = json.loads(text)["unreadable"] if text else {}
    except (ValueError, KeyError, TypeError):
        return ["snapshot.json of the results is not what orchestrator.snapshot writes"]
    return [f"Unreadable part file of a source, left out of this snapshot: {path}: {why}"
            for path, why in sorted(dict(left_out).items())]


def read_likelihood(directory: Path) -> pd.DataFrame:
    """Every `*.csv` of the likelihood study under `directory`, tagged with its file stem."""
    frames = [pd.read_csv(path).assign(source=path.stem) for path in sorted(directory.glob("*.csv"))]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
