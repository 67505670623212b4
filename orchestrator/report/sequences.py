"""The tracking grids' tables: how well each sampler keeps track of a moving camera.

A tracking trial (a grid with ``sequence``, :mod:`nerfloc_core.track`) has a trials row (the
sequence's settings in ``sequence``, ``sequence_length``, ``motion_*``) and one frames row per
frame. A cell is a dataset, mode and sampler, and, where the results hold more than one, a
per-frame budget (poses x pixels x points x iterations) and a sequence setting; its numbers are
over the frames of its n sequences.
"""

from __future__ import annotations

import pandas as pd

from nerfloc_core.track import LOST_PCT
from orchestrator.report.order import ordered
from orchestrator.report.table import Table

ROWS = ["dataset", "mode", "sampler"]
BUDGET = ["n_poses", "n_pixels", "n_pts", "iterations"]
SEQUENCE = ["sequence", "sequence_length", "motion_rotation_deg", "motion_translation"]


def tracked(trials: pd.DataFrame) -> pd.Series:
    """Which rows (n,) are tracking trials'."""
    return trials["sequence"].notna() if "sequence" in trials else pd.Series(False, index=trials.index)


def cell_keys(trials: pd.DataFrame) -> list[str]:
    """dataset, mode, sampler, then the budget's and the sequence's columns that vary."""
    varying = [c for c in BUDGET + SEQUENCE if trials[c].nunique(dropna=False) > 1]
    return ROWS + (["budget"] if set(varying) & set(BUDGET) else []) + [c for c in varying if c in SEQUENCE]


def with_budget(trials: pd.DataFrame) -> pd.DataFrame:
    return trials.assign(budget=[f"{p}p×{px}px×{pts}pts×{it}it" for p, px, pts, it in
                                 trials[BUDGET].itertuples(index=False)])


def tracking_data(trials: pd.DataFrame, frames: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """One row per cell: n_sequences, first_frame_error_pct (frame 0's mean error),
    mean_error_pct_after_first, frames_after_first, frames_lost (of them, error above LOST_PCT),
    forward_passes_per_frame (over every frame); and the cell's key columns."""
    keys = cell_keys(trials)
    rows = with_budget(trials)[["trial_id", *keys]]
    joined = ordered(frames.merge(rows, on="trial_id"))
    later, first = joined[joined["frame"] > 0], joined[joined["frame"] == 0]
    groups = [joined.groupby(keys, observed=True), later.groupby(keys, observed=True)]
    data = pd.DataFrame({
        "n_sequences": groups[0]["trial_id"].nunique(),
        "first_frame_error_pct": first.groupby(keys, observed=True)["error_pct"].mean(),
        "mean_error_pct_after_first": groups[1]["error_pct"].mean(),
        "frames_after_first": groups[1]["error_pct"].size(),
        "frames_lost": groups[1]["error_pct"].agg(lambda e: int((e > LOST_PCT).sum())),
        "forward_passes_per_frame": groups[0]["forward_passes"].mean(),
    }).reset_index()
    return data.astype({k: str for k in ROWS}).reset_index(drop=True), keys


def tracking_table(trials: pd.DataFrame, frames: pd.DataFrame) -> Table:
    data, keys = tracking_data(trials, frames)
    display = pd.DataFrame({
        "first frame error (%)": data["first_frame_error_pct"].map("{:.2f}".format),
        "mean error after the first (%)": data["mean_error_pct_after_first"].map("{:.2f}".format),
        "frames lost": [f"{lost} of {n}" for lost, n in zip(data["frames_lost"], data["frames_after_first"])],
        "forward passes per frame": data["forward_passes_per_frame"].map("{:,.0f}".format),
        "n sequences": data["n_sequences"].astype(str),
    })
    display.index = pd.MultiIndex.from_frame(data[keys].astype(str))
    lowest = data.groupby([*(k for k in keys if k != "sampler")], observed=True)["mean_error_pct_after_first"]
    best = data["mean_error_pct_after_first"].eq(lowest.transform("min"))
    bold = pd.DataFrame(False, index=display.index, columns=display.columns)
    bold["mean error after the first (%)"] = best.to_numpy()
    return Table(
        name="tracking",
        title="Tracking a moving camera",
        caption=(f"Per cell, over its n sequences: the first frame's mean error (%), the mean error of the later frames "
                 f"(each started from the motion model's prediction), how many later frames were lost (error above "
                 f"{LOST_PCT:g}%), and the forward passes per frame. Lowest mean error per dataset and mode (and budget "
                 f"and sequence settings, where they vary) in bold."),
        data=data,
        display=display,
        bold=bold,
    )


def error_by_frame_table(trials: pd.DataFrame, frames: pd.DataFrame) -> Table:
    """Mean error (%) of each frame index per cell (columns: frame 0, 1, ...)."""
    keys = cell_keys(trials)
    joined = ordered(frames.merge(with_budget(trials)[["trial_id", *keys]], on="trial_id"))
    wide = joined.pivot_table(index=keys, columns="frame", values="error_pct", aggfunc="mean", observed=True)
    wide = wide.sort_index(kind="stable")
    data = wide.copy()
    data.columns = [f"frame_{k}" for k in data.columns]
    data = data.reset_index().astype({k: str for k in ROWS})
    display = wide.map(lambda v: "–" if pd.isna(v) else f"{v:.2f}")
    display.columns = [str(k) for k in wide.columns]
    display.index = pd.MultiIndex.from_frame(wide.index.to_frame(index=False).astype(str))
    return Table(
        name="tracking_by_frame",
        title="Error per frame",
        caption="Mean pose error (%) over each cell's sequences at each frame (0: the first, localised from the "
                "training poses' range; later: from the motion model).",
        data=data,
        display=display,
    )


def tracking_tables(trials: pd.DataFrame, frames: pd.DataFrame) -> list[Table]:
    """The tracking tables of the tracking trials among ``trials`` (none where there are none)."""
    trials = trials[tracked(trials)]
    frames = frames[frames["trial_id"].isin(trials["trial_id"])] if len(frames) else frames
    if trials.empty or frames.empty:
        return []
    return [tracking_table(trials, frames), error_by_frame_table(trials, frames)]

