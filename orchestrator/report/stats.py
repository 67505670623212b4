"""Statistics beyond the paper: paired sampler comparisons on matched grid cells."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pandas as pd
from scipy import stats

from orchestrator.report.order import ordered
from orchestrator.report.table import Table

# Trials of different samplers are paired when they agree on all of these.
CELL = ["mode", "dataset", "n_poses", "n_pixels", "n_pts", "seed", "query_view"]


def holm(p_values: np.ndarray) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values (step-down: the k-th smallest times m - k + 1, monotone)."""
    p = np.asarray(p_values, dtype=float)
    order = np.argsort(p)
    scaled = (len(p) - np.arange(len(p))) * p[order]
    adjusted = np.empty_like(p)
    adjusted[order] = np.minimum(1.0, np.maximum.accumulate(scaled))
    return adjusted


def sampler_pairs(trials: pd.DataFrame) -> pd.DataFrame:
    """Wilcoxon signed-rank test of the final error for every pair of samplers, on matched cells.

    One row per pair (a, b): n_cells, median of error_a - error_b, the share of cells where a is
    lower, the two-sided p-value and the Holm-adjusted p-value over all pairs.
    """
    cell = [column for column in CELL if column in trials]
    wide = ordered(trials).pivot_table(index=cell, columns="sampler", values="error_pct", observed=True)
    rows = []
    for a, b in combinations(wide.columns, 2):
        both = wide[[a, b]].dropna()
        diff = both[a] - both[b]
        rows.append({
            "sampler_a": a, "sampler_b": b, "n_cells": len(diff),
            "median_difference_pct": diff.median(), "a_lower_share": (diff < 0).mean(),
            "p_value": stats.wilcoxon(diff).pvalue if diff.ne(0).any() else np.nan,
        })  # fmt: skip
    data = pd.DataFrame(rows, columns=["sampler_a", "sampler_b", "n_cells", "median_difference_pct",
                                       "a_lower_share", "p_value"])  # fmt: skip
    tested = data["p_value"].notna()
    data["p_holm"] = np.nan
    data.loc[tested, "p_holm"] = holm(data.loc[tested, "p_value"].to_numpy())
    return data.astype({"sampler_a": str, "sampler_b": str})


def sampler_pairs_table(trials: pd.DataFrame) -> Table:
    data = sampler_pairs(trials)
    display = pd.DataFrame({
        "cells": data["n_cells"].astype(str),
        "median error a − b (%)": data["median_difference_pct"].map("{:+.2f}".format),
        "a lower in": data["a_lower_share"].map("{:.0%}".format),
        "p": data["p_value"].map(_p),
        "p (Holm)": data["p_holm"].map(_p),
    })  # fmt: skip
    display.index = pd.MultiIndex.from_frame(data[["sampler_a", "sampler_b"]], names=["a", "b"])
    return Table(
        name="sampler_pairs",
        title="Paired sampler comparisons",
        caption=(
            "Wilcoxon signed-rank test (two-sided) of final pose error between samplers a and b on "
            "matched cells (same mode, dataset, N_poses, N_pixels, N_pts, seed, query view); "
            "p-values Holm-corrected over all pairs. Bold: p (Holm) < 0.05."
        ),
        data=data,
        display=display,
        bold=pd.DataFrame({c: (c == "p (Holm)") & data["p_holm"].lt(0.05).to_numpy() for c in display},
                          index=display.index),
    )


def _p(p: float) -> str:
    return "n/a" if pd.isna(p) else f"{p:.2g}"


def against_best(trials: pd.DataFrame, best: str = "MSERrand") -> pd.DataFrame:
    """Per dataset, ``best`` against every other sampler on matched cells: the cells, the share
    where ``best`` errs less, and the one-sided Wilcoxon p-value of ``best`` erring less (the
    paper's claim that stable features beat corners is MSERrand against ORB)."""
    cell = [column for column in CELL if column in trials and column != "dataset"]
    rows = []
    for dataset, group in ordered(trials).groupby("dataset", observed=True):
        wide = group.pivot_table(index=cell, columns="sampler", values="error_pct", observed=True)
        if best not in wide:
            continue
        for other in [c for c in wide.columns if c != best]:
            diff = (wide[best] - wide[other]).dropna()
            rows.append({"dataset": dataset, "sampler": other, "n_cells": len(diff),
                         "best_lower_share": (diff < 0).mean() if len(diff) else np.nan,
                         "p_best_lower": stats.wilcoxon(diff, alternative="less").pvalue if diff.ne(0).any()
                         else np.nan})  # fmt: skip
    return pd.DataFrame(rows, columns=["dataset", "sampler", "n_cells", "best_lower_share", "p_best_lower"])


def against_best_table(trials: pd.DataFrame, best: str = "MSERrand") -> Table:
    data = against_best(trials, best)
    display = pd.DataFrame({
        "cells": data["n_cells"].astype(str),
        f"{best} lower in": data["best_lower_share"].map(lambda v: "n/a" if pd.isna(v) else f"{v:.0%}"),
        "p (one-sided)": data["p_best_lower"].map(_p),
    })  # fmt: skip
    display.index = pd.MultiIndex.from_frame(data[["dataset", "sampler"]].astype(str), names=["dataset", "against"])
    return Table(
        name="against_mserrand",
        title=f"{best} against each sampler, per dataset",
        caption=(f"One-sided Wilcoxon signed-rank test of {best} erring less than the other sampler on matched "
                 "cells of one dataset (same mode, N_poses, N_pixels, N_pts, seed, query view). Bold: p < 0.01."),
        data=data,
        display=display,
        bold=pd.DataFrame({c: (c == "p (one-sided)") & data["p_best_lower"].lt(0.01).to_numpy() for c in display},
                          index=display.index),
    )
