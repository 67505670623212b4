"""The report's tables of the replicate-level statistics (:mod:`orchestrator.report.replicate_statistics`).

``n`` (replicates) stands beside every interval and p-value.
"""

from __future__ import annotations

import pandas as pd

from orchestrator.report.replicate_statistics import (against_best, convergence_by_replicate, rank_agreement,
                                                      sampler_pairs, unit_means, unit_order, variance_components)
from orchestrator.report.table import Table


def format_interval(mean: float, low: float, high: float, n: int) -> str:
    """"4.12 [3.10, 5.31] n=20"; without an interval where n < 2."""
    if pd.isna(low):
        return f"{mean:.2f} (n={n})"
    return f"{mean:.2f} [{low:.2f}, {high:.2f}] n={n}"


def against_best_table(trials: pd.DataFrame, best: str = "MSERrand") -> Table:
    data = against_best(trials, best)
    display = pd.DataFrame({
        f"{best} lower in": [f"{k} of {n}" for k, n in zip(data["a_lower"], data["n_replicates"])],
        f"mean {best} − other (%)": [_signed_interval(*row) for row in
                                     data[["mean_difference_pct", "ci95_low_pct", "ci95_high_pct"]].itertuples(index=False)],
        "p Wilcoxon": data["p_wilcoxon"].map(_p),
        "p sign": data["p_sign"].map(_p),
    })  # fmt: skip
    display.index = pd.MultiIndex.from_frame(data[["dataset", "mode", "against"]].astype(str))
    return Table(
        name="against_mserrand_replicates",
        title=f"{best} against each sampler, over replicates",
        caption=(f"Per replicate, the mean over its matched cells of {best}'s final error minus the other "
                 "sampler's (in one mode, or both); over the n replicates: how many favour "
                 f"{best}, the mean difference with its 95% bootstrap interval, and one-sided p-values of "
                 f"{best} erring less (Wilcoxon signed-rank; sign test). Bold: p Wilcoxon < 0.01."),
        data=data,
        display=display,
        bold=pd.DataFrame({c: (c == "p Wilcoxon") & data["p_wilcoxon"].lt(0.01).to_numpy() for c in display},
                          index=display.index),
    )


def sampler_pairs_table(trials: pd.DataFrame) -> Table:
    data = sampler_pairs(trials)
    display = pd.DataFrame({
        "a lower in": [f"{k} of {n}" for k, n in zip(data["a_lower"], data["n_replicates"])],
        "mean a − b (%)": [_signed_interval(*row) for row in
                           data[["mean_difference_pct", "ci95_low_pct", "ci95_high_pct"]].itertuples(index=False)],
        "p": data["p_wilcoxon"].map(_p),
        "p (Holm)": data["p_holm"].map(_p),
    })  # fmt: skip
    display.index = pd.MultiIndex.from_frame(data[["dataset", "sampler_a", "sampler_b"]].astype(str),
                                             names=["dataset", "a", "b"])
    return Table(
        name="sampler_pairs_replicates",
        title="Paired sampler comparisons, over replicates",
        caption=("Per replicate, the mean over its matched cells (both modes) of sampler a's final error minus "
                 "b's; over the n replicates: in how many a errs less (the ordering), the mean difference with "
                 "its 95% bootstrap interval, the two-sided Wilcoxon signed-rank p and the p Holm-corrected over "
                 "the dataset's pairs. Bold: p (Holm) < 0.05."),
        data=data,
        display=display,
        bold=pd.DataFrame({c: (c == "p (Holm)") & data["p_holm"].lt(0.05).to_numpy() for c in display},
                          index=display.index),
    )


def per_replicate_table(trials: pd.DataFrame) -> Table:
    """Each sampler's mean error (both modes) per replicate, with the replicate's view."""
    means = unit_means(trials)
    pooled = means.groupby(["dataset", "unit", "sampler"], observed=True).agg(
        error_pct=("error_pct", "mean"), query_view=("query_view", "first"), n_cells=("n_cells", "sum")).reset_index()
    data = pooled.pivot_table(index=["dataset", "unit", "query_view"], columns="sampler", values="error_pct",
                              observed=True)
    data = data.reset_index()
    data = data.iloc[unit_order(data)].reset_index(drop=True)
    samplers = [c for c in data.columns if c not in ("dataset", "unit", "query_view")]
    display = data[samplers].map(lambda v: "" if pd.isna(v) else f"{v:.1f}")
    display.columns = [str(c) for c in samplers]
    display.index = pd.MultiIndex.from_frame(data[["dataset", "unit", "query_view"]].astype(str),
                                             names=["dataset", "replicate", "view"])
    best = data[samplers].astype(float)
    return Table(
        name="per_replicate",
        title="Mean error per replicate",
        caption=("Each sampler's mean final error (%) per replicate (one start on one test view), over both modes "
                 "and the replicate's matched cells. Best of each replicate in bold."),
        data=data.rename(columns=str),
        display=display,
        bold=pd.DataFrame(best.eq(best.min(axis=1), axis=0).to_numpy(), index=display.index, columns=display.columns),
    )


def rank_agreement_table(trials: pd.DataFrame, reference: pd.DataFrame) -> Table:
    data = rank_agreement(trials, reference)
    display = pd.DataFrame({
        "Spearman (pooled)": [_rho_interval(*row) for row in data[["spearman_rho", "ci95_low", "ci95_high"]].itertuples(index=False)],
        "replicates": data["n_replicates"].astype(str).to_numpy(),
        "median per replicate": data["median_replicate_rho"].map("{:+.2f}".format).to_numpy(),
        "replicates with rho > 0.5": [f"{k} of {n}" for k, n in zip(data["replicates_rho_above_half"], data["n_replicates"])],
    }, index=pd.Index(data["dataset"].astype(str), name="dataset"))  # fmt: skip
    return Table(
        name="rank_agreement_replicates",
        title="Ranking agreement with the paper, over replicates",
        caption=("Spearman rank correlation between our and the paper's mean errors over the (mode, sampler) "
                 "cells of each dataset, ours the mean over replicates, with its 95% percentile-bootstrap interval "
                 "(replicates resampled); the median of the per-replicate correlations and how many replicates "
                 "alone agree at rho > 0.5."),
        data=data,
        display=display,
    )


def variance_table(trials: pd.DataFrame) -> Table:
    data = variance_components(trials)
    display = pd.DataFrame({
        "replicates": data["n_replicates"].astype(str).to_numpy(), "views": data["n_views"].astype(str).to_numpy(),
        **{name: data[name].map(lambda v: "n/a" if pd.isna(v) else f"{v:.0%}").to_numpy()
           for name in ("view", "start", "setting", "residual")},
    }, index=pd.Index(data["dataset"].astype(str), name="dataset"))  # fmt: skip
    return Table(
        name="variance_components",
        title="Where the error's variance comes from",
        caption=("Shares of the final error's sum of squares over the matched trials: between query views, between "
                 "starts of one view (replicates), between settings (mode, sampler, N_poses, N_pixels, N_pts), and "
                 "the rest (how a start and a setting interact). Exact for a balanced design; a negative rest "
                 "means it is not balanced."),
        data=data,
        display=display,
    )


def convergence_table(trials: pd.DataFrame, iterations: pd.DataFrame) -> Table:
    data = convergence_by_replicate(trials, iterations)
    display = pd.DataFrame({
        "view": data["query_view"].astype(str),
        "error after iteration 1 (%)": data["start_error_pct"].map("{:.1f}".format),
        "final error (%)": data["final_error_pct"].map("{:.1f}".format),
        "trials improved": data["improved_share"].map("{:.0%}".format),
        "trials ≤ 10%": data["converged_share"].map("{:.0%}".format),
    })  # fmt: skip
    display.index = pd.MultiIndex.from_frame(data[["dataset", "unit"]].astype(str), names=["dataset", "replicate"])
    return Table(
        name="convergence_by_replicate",
        title="Does each start converge?",
        caption=("Per replicate (one start on one view), over its matched trials of every sampler and mode: the mean "
                 "error of the estimate after the first iteration (the start) and at the end, the share of trials "
                 "that ended below their start, and the share that ended at ≤ 10% error."),
        data=data,
        display=display,
    )


def _signed_interval(mean: float, low: float, high: float) -> str:
    if pd.isna(mean):
        return "n/a"
    text = f"{mean:+.2f}"
    return text if pd.isna(low) else f"{text} [{low:+.2f}, {high:+.2f}]"


def _rho_interval(rho: float, low: float, high: float) -> str:
    if pd.isna(rho):
        return "n/a"
    return f"{rho:+.2f}" if pd.isna(low) else f"{rho:+.2f} [{low:+.2f}, {high:+.2f}]"


def _p(p: float) -> str:
    return "n/a" if pd.isna(p) else f"{p:.2g}"
