"""Reading a results location (ARCHITECTURE.md "Results layout") for the report.

What counts as data: per trial_id the last `ok` attempt (`orchestrator.storage` decides which);
failed attempts never count, and a trial with no `ok` attempt is reported as failed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from orchestrator.storage import ResultStore, local_path, read_file


@dataclass
class Results:
    location: str
    trials: pd.DataFrame  # one row per trial: its last ok attempt
    iterations: pd.DataFrame  # one row per (trial, iteration) of those attempts
    failed: pd.DataFrame  # the last attempt of each trial with no ok attempt
    likelihood: pd.DataFrame  # the likelihood study's rows (likelihood/*.csv), with `source`
    grid_text: str | None  # the launched grid (grid.yaml), if present
    unreadable: dict[str, str] = field(default_factory=dict)  # part files skipped -> why


def read_results(location: str | Path) -> Results:
    store = ResultStore(location)
    latest = store.trials()
    ok = latest["status"] == "ok"
    trials = latest[ok].reset_index(drop=True)
    iterations = store.iterations()
    iterations = iterations[iterations["trial_id"].isin(trials["trial_id"])]
    directory = local_path(location)
    return Results(
        location=str(location),
        trials=trials,
        iterations=iterations.sort_values(["trial_id", "iteration"]).reset_index(drop=True),
        failed=latest[~ok].reset_index(drop=True),
        likelihood=read_likelihood(directory / "likelihood") if directory else pd.DataFrame(),
        grid_text=read_text(store, "grid.yaml"),
        unreadable=store.unreadable,
    )


def read_text(store: ResultStore, name: str) -> str | None:
    """A text file at the top of the results location, or None where there is none."""
    data = read_file(store.fs, store.path(name), missing_ok=True)
    return None if data is None else data.decode()


def read_likelihood(directory: Path) -> pd.DataFrame:
    """Every `*.csv` of the likelihood study under `directory`, tagged with its file stem."""
    frames = [pd.read_csv(path).assign(source=path.stem) for path in sorted(directory.glob("*.csv"))]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
