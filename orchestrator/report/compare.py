"""Our tables beside the paper's published figures (`orchestrator/reference/`), and how well the
sampler rankings agree (Spearman correlation per dataset)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from orchestrator.report.order import KEYS, ordered
from orchestrator.report.replicate_statistics import spearman
from orchestrator.report.paper_tables import format_count
from orchestrator.report.table import MISSING, NONE_REACHED, Table

REFERENCE = Path(__file__).resolve().parents[1] / "reference"


@dataclass
class Quantity:
    """One column compared with the paper."""

    name: str  # table name stem
    label: str  # as shown
    column: str  # in both our data and the reference CSV
    reference: str  # reference CSV file name
    fmt: Callable[[float], str] = "{:.2f}".format
    target: bool = False  # NaN means "never reached the target": ranks last, shown as "–"
    # the paper's 95% half-width in the reference CSV, and ours as a Student t over trials (for the comparison only)
    paper_spread: str | None = None
    our_spread: str | None = None


QUANTITIES = [
    Quantity("mean_error", "Mean error (%)", "mean_error_pct", "paper_table_mean_error.csv",
             paper_spread="ci95_halfwidth_pct", our_spread="paper_t_ci95_halfwidth_pct"),
    Quantity("te", "Translation error (%)", "translation_error_pct", "paper_table_te_re_100px_45poses.csv"),
    Quantity("re", "Rotation error (%)", "rotation_error_pct", "paper_table_te_re_100px_45poses.csv"),
    Quantity(
        "forward_passes", "Forward passes to ≤ 10%", "forward_passes",
        "paper_table_forward_passes_to_10pct.csv", fmt=format_count, target=True,
    ),
]  # fmt: skip


def reference(name: str) -> pd.DataFrame:
    """The paper's published table of the quantity ``name`` (``orchestrator/reference/``)."""
    quantity = next(q for q in QUANTITIES if q.name == name)
    return pd.read_csv(REFERENCE / quantity.reference)


def paired(ours: pd.DataFrame, quantity: Quantity) -> pd.DataFrame:
    """Every paper cell with ours beside it: columns KEYS, paper, ours, difference, n_trials (and
    paper_spread, ours_spread where the quantity has them).

    `n_trials` is 0 where we have no trials for the cell (ours "missing").
    """
    spreads = {quantity.paper_spread: "paper_spread"} if quantity.paper_spread else {}
    paper = reference(quantity.name)[KEYS + [quantity.column, *spreads]].rename(columns=spreads)
    extra = [quantity.our_spread] if quantity.our_spread else []
    ours = ours[KEYS + [quantity.column, "n_trials", *extra]].rename(columns={quantity.our_spread: "ours_spread"})
    merged = paper.merge(ours.astype({k: str for k in KEYS}), on=KEYS, how="left", suffixes=("_paper", "_ours"))
    merged = merged.rename(columns={f"{quantity.column}_paper": "paper", f"{quantity.column}_ours": "ours"})
    merged["ours"] = merged["ours"].astype(float)  # counts come as nullable integers
    merged["n_trials"] = merged["n_trials"].fillna(0).astype(int)
    merged["difference"] = merged["ours"] - merged["paper"]
    spread_columns = ["paper_spread", "ours_spread"] if quantity.paper_spread else []
    return ordered(merged[KEYS + ["paper", "ours", "difference", "n_trials", *spread_columns]])


def datasets_in_both(data: pd.DataFrame) -> list[str]:
    """The paper's datasets (in its order) for which we have trials."""
    present = data.loc[data["n_trials"] > 0, "dataset"].astype(str)
    return [d for d in data["dataset"].cat.categories if d in set(present)]


def comparison_table(ours: pd.DataFrame, quantity: Quantity, setting: str) -> Table | None:
    """Ours beside the paper's, for the datasets both have (None where there is none)."""
    data = paired(ours, quantity)
    shared = datasets_in_both(data)
    if not shared:
        return None
    data = data[data["dataset"].astype(str).isin(shared)].reset_index(drop=True)
    spread = quantity.paper_spread is not None

    def cell(value: float, half: float = np.nan, have: bool = True) -> str:
        if not have:
            return MISSING
        if pd.isna(value):
            return NONE_REACHED if quantity.target else ""
        return quantity.fmt(value) + ("" if pd.isna(half) else f" ± {quantity.fmt(half)}")

    ours_half = data["ours_spread"] if spread else pd.Series(np.nan, index=data.index)
    paper_half = data["paper_spread"] if spread else pd.Series(np.nan, index=data.index)
    shown = pd.DataFrame({
        "ours": [cell(v, h, n > 0) for v, h, n in zip(data["ours"], ours_half, data["n_trials"])],
        "paper": [cell(v, h) for v, h in zip(data["paper"], paper_half)],
        "difference": [
            MISSING if n == 0 else ("" if pd.isna(v) else ("+" if v >= 0 else "−") + quantity.fmt(abs(v)))
            for v, n in zip(data["difference"], data["n_trials"])
        ],
    })  # fmt: skip
    wide = shown.assign(**data[KEYS]).pivot(index=["mode", "sampler"], columns="dataset")
    wide = wide.swaplevel(axis=1)[shared]
    t_note = (" ±: the paper's 95% confidence half-width (over its runs; the method is not stated) and ours "
              "computed as the paper's table suggests, a Student-t over trials, for this comparison only: it "
              "counts every trial as independent, which they are not (the replicate-level intervals are in "
              "the mean error table).") if spread else ""
    return Table(
        name=f"compare_{quantity.name}",
        title=f"{quantity.label}: ours and the paper's",
        caption=(
            f"{setting} Difference = ours − paper. {MISSING}: no trials of ours for the cell"
            + (f"; {NONE_REACHED}: no trial reached ≤ 10%." if quantity.target else ".") + t_note
        ),
        data=data,
        display=wide.rename_axis(columns=[None, None]),
    )


def rank_agreement(ours: dict[str, pd.DataFrame]) -> Table | None:
    """Spearman correlation between our and the paper's (mode, sampler) values per dataset.

    `ours` maps each Quantity name to our data for it. Cells without trials of ours are left
    out; for forward passes "never reached" ranks last on both sides.
    """
    rows = []
    for quantity in QUANTITIES:
        data = paired(ours[quantity.name], quantity)
        shared = datasets_in_both(data)
        data = data[data["n_trials"] > 0]
        if quantity.target:
            data = data.fillna({"ours": np.inf, "paper": np.inf})
        for dataset in shared:
            cells = data[data["dataset"] == dataset].dropna(subset=["ours", "paper"])
            rows.append({"quantity": quantity.label, "dataset": dataset, "n_cells": len(cells),
                         "spearman_rho": spearman(cells["ours"], cells["paper"])})  # fmt: skip
    if not rows:
        return None
    data = pd.DataFrame(rows)
    shown = data.assign(
        cell=[
            MISSING if n == 0 else ("n/a" if pd.isna(rho) else f"{rho:+.2f}") + f" (n={n})"
            for rho, n in zip(data["spearman_rho"], data["n_cells"])
        ]
    )
    display = shown.pivot(index="quantity", columns="dataset", values="cell")
    display = display.loc[[q.label for q in QUANTITIES if q.label in display.index], list(dict.fromkeys(data["dataset"]))]
    return Table(
        name="rank_agreement",
        title="Sampler ranking agreement with the paper",
        caption=(
            "Spearman rank correlation between our and the paper's values over the (mode, sampler) "
            "cells of each dataset (n = cells with trials of ours; n/a with fewer than 3 cells or "
            f"constant values; {MISSING}: no trials of ours). For forward passes, never reaching "
            "≤ 10% ranks last."
        ),
        data=data,
        display=display.rename_axis(columns=None),
    )
