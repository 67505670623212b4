"""Our tables beside the paper's published figures (`orchestrator/reference/`), and how well the
sampler rankings agree (Spearman correlation per dataset)."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from orchestrator.report.order import KEYS, ordered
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


QUANTITIES = [
    Quantity("mean_error", "Mean error (%)", "mean_error_pct", "paper_table_mean_error.csv"),
    Quantity("te", "Translation error (%)", "translation_error_pct", "paper_table_te_re_100px_45poses.csv"),
    Quantity("re", "Rotation error (%)", "rotation_error_pct", "paper_table_te_re_100px_45poses.csv"),
    Quantity(
        "forward_passes", "Forward passes to ≤ 10%", "forward_passes",
        "paper_table_forward_passes_to_10pct.csv", fmt=format_count, target=True,
    ),
]  # fmt: skip


def paired(ours: pd.DataFrame, quantity: Quantity) -> pd.DataFrame:
    """Every paper cell with ours beside it: columns KEYS, paper, ours, difference, n_trials.

    `n_trials` is 0 where we have no trials for the cell (ours "missing").
    """
    paper = pd.read_csv(REFERENCE / quantity.reference)[KEYS + [quantity.column]]
    merged = paper.merge(ours[KEYS + [quantity.column, "n_trials"]].astype({k: str for k in KEYS}),
                         on=KEYS, how="left", suffixes=("_paper", "_ours"))  # fmt: skip
    merged = merged.rename(columns={f"{quantity.column}_paper": "paper", f"{quantity.column}_ours": "ours"})
    merged["ours"] = merged["ours"].astype(float)  # counts come as nullable integers
    merged["n_trials"] = merged["n_trials"].fillna(0).astype(int)
    merged["difference"] = merged["ours"] - merged["paper"]
    return ordered(merged[KEYS + ["paper", "ours", "difference", "n_trials"]])


def comparison_table(ours: pd.DataFrame, quantity: Quantity, setting: str) -> Table:
    data = paired(ours, quantity)

    def cell(value: float, have: bool = True) -> str:
        if not have:
            return MISSING
        if pd.isna(value):
            return NONE_REACHED if quantity.target else ""
        return quantity.fmt(value)

    shown = pd.DataFrame({
        "ours": [cell(v, n > 0) for v, n in zip(data["ours"], data["n_trials"])],
        "paper": [cell(v) for v in data["paper"]],
        "difference": [
            MISSING if n == 0 else ("" if pd.isna(v) else ("+" if v >= 0 else "−") + quantity.fmt(abs(v)))
            for v, n in zip(data["difference"], data["n_trials"])
        ],
    })  # fmt: skip
    wide = shown.assign(**data[KEYS]).pivot(index=["mode", "sampler"], columns="dataset")
    wide = wide.swaplevel(axis=1)[list(data["dataset"].cat.remove_unused_categories().cat.categories)]
    return Table(
        name=f"compare_{quantity.name}",
        title=f"{quantity.label}: ours and the paper's",
        caption=(
            f"{setting} Difference = ours − paper. {MISSING}: no trials of ours for the cell"
            + (f"; {NONE_REACHED}: no trial reached ≤ 10%." if quantity.target else ".")
        ),
        data=data,
        display=wide.rename_axis(columns=[None, None]),
    )


def rank_agreement(ours: dict[str, pd.DataFrame]) -> Table:
    """Spearman correlation between our and the paper's (mode, sampler) values per dataset.

    `ours` maps each Quantity name to our data for it. Cells without trials of ours are left
    out; for forward passes "never reached" ranks last on both sides.
    """
    rows = []
    for quantity in QUANTITIES:
        data = paired(ours[quantity.name], quantity)
        data = data[data["n_trials"] > 0]
        if quantity.target:
            data = data.fillna({"ours": np.inf, "paper": np.inf})
        for dataset in data["dataset"].cat.categories:
            cells = data[data["dataset"] == dataset].dropna(subset=["ours", "paper"])
            rows.append({"quantity": quantity.label, "dataset": dataset, "n_cells": len(cells),
                         "spearman_rho": _spearman(cells["ours"], cells["paper"])})  # fmt: skip
    data = pd.DataFrame(rows)
    shown = data.assign(
        cell=[
            MISSING if n == 0 else ("n/a" if pd.isna(rho) else f"{rho:+.2f}") + f" (n={n})"
            for rho, n in zip(data["spearman_rho"], data["n_cells"])
        ]
    )
    display = shown.pivot(index="quantity", columns="dataset", values="cell")
    display = display.loc[[q.label for q in QUANTITIES], list(dict.fromkeys(data["dataset"]))]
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


def _spearman(a: pd.Series, b: pd.Series) -> float:
    if len(a) < 3:
        return np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.ConstantInputWarning)
        return float(stats.spearmanr(a, b).statistic)
