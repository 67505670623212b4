"""Statistics at the level of the replicate: the unit of replication is one start on one view.

Every trial of a replicate (or, in grids written before replicates, of a seed) shares its query
view and its initial particles, so its trials are not independent experiments. Here each
replicate of a dataset is one observation:

- :func:`unit_means`: per replicate, each (mode, sampler)'s mean error over the replicate's
  matched settings (the N_poses, N_pixels, N_pts at which every (mode, sampler) of the dataset
  finished), so every replicate weighs the same and the samplers are compared on the same cells;
- intervals are percentile bootstraps over replicates (``scipy.stats.bootstrap``): they stay
  inside the range of the replicate means, so an error interval is never negative;
- paired tests are over per-replicate differences (Wilcoxon signed-rank and a sign test);
- the rank agreement with the paper has a bootstrap interval over replicates.

``n`` (replicates) stands beside every interval and p-value.
"""

from __future__ import annotations

import warnings
from itertools import combinations

import numpy as np
import pandas as pd
from scipy import stats

from nerfloc_core.localise import TEN_PERCENT
from orchestrator.report.order import KEYS, ordered
from orchestrator.report.table import Table

SETTING = ["n_poses", "n_pixels", "n_pts"]  # a cell of a replicate
CONFIDENCE = 0.95
N_RESAMPLES = 2000


def unit_labels(trials: pd.DataFrame) -> pd.Series:
    """Each trial's replicate (n,): "r<replicate>" (seed s > 0: "s<seed> r<replicate>"), or
    "seed <s>" for trials of grids without replicates (one start per seed)."""
    seed = trials["seed"].astype("int64").astype(str)
    if "replicate" not in trials:
        return "seed " + seed
    replicate = trials["replicate"]
    has = replicate.notna()
    label = "seed " + seed
    stated = "r" + replicate[has].astype("int64").astype(str)
    prefix = np.where(trials.loc[has, "seed"].astype("int64") == 0, "", "s" + seed[has] + " ")
    label[has] = prefix + stated
    return label


def with_units(trials: pd.DataFrame) -> pd.DataFrame:
    """``trials`` with a ``unit`` column (:func:`unit_labels`) and mode, sampler, dataset ordered."""
    return ordered(trials).assign(unit=unit_labels(trials).to_numpy())


def matched(trials: pd.DataFrame) -> pd.DataFrame:
    """The trials of cells (dataset, unit, setting) in which every (mode, sampler) of the dataset
    finished, with a ``unit`` column: the replicate-level statistics compare like with like."""
    trials = with_units(trials)
    arm = trials["mode"].astype(str) + "/" + trials["sampler"].astype(str)
    arms_of_dataset = arm.groupby(trials["dataset"], observed=True).transform("nunique")
    arms_of_cell = arm.groupby([trials[c] for c in ["dataset", "unit", *SETTING]], observed=True).transform("nunique")
    return trials[arms_of_cell == arms_of_dataset]


def unit_means(trials: pd.DataFrame, value: str = "error_pct") -> pd.DataFrame:
    """Per (dataset, unit, mode, sampler): the mean of ``value`` over the unit's matched cells,
    with the unit's query view and its number of cells. Columns: dataset, unit, query_view, mode,
    sampler, <value>, n_cells."""
    data = matched(trials)
    groups = data.groupby(["dataset", "unit", "mode", "sampler"], observed=True)
    means = groups.agg(**{value: (value, "mean"), "n_cells": (value, "size"), "query_view": ("query_view", "first")})
    return means.reset_index()


def interval(values: np.ndarray, confidence: float = CONFIDENCE, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of ``values`` (n,) over its entries; NaN with
    fewer than two, the value itself where all are equal."""
    values = np.asarray(values, dtype=float)
    if len(values) < 2:
        return np.nan, np.nan
    if np.all(values == values[0]):
        return float(values[0]), float(values[0])
    result = stats.bootstrap((values,), np.mean, confidence_level=confidence, n_resamples=N_RESAMPLES,
                             method="percentile", rng=np.random.default_rng(seed))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def mean_error_data(trials: pd.DataFrame) -> pd.DataFrame:
    """Per (mode, sampler, dataset): the mean over replicates of the replicate means, its
    bootstrap interval over replicates and the number of replicates."""
    means = unit_means(trials)
    rows = []
    for (mode, sampler, dataset), group in means.groupby(KEYS, observed=True):
        low, high = interval(group["error_pct"].to_numpy())
        rows.append({"mode": mode, "sampler": sampler, "dataset": dataset, "mean_error_pct": group["error_pct"].mean(),
                     "ci95_low_pct": low, "ci95_high_pct": high, "n_replicates": len(group)})
    return ordered(pd.DataFrame(rows, columns=KEYS + ["mean_error_pct", "ci95_low_pct", "ci95_high_pct",
                                                     "n_replicates"]))


def format_interval(mean: float, low: float, high: float, n: int) -> str:
    """"4.12 [3.10, 5.31] n=20"; without an interval where n < 2."""
    if pd.isna(low):
        return f"{mean:.2f} (n={n})"
    return f"{mean:.2f} [{low:.2f}, {high:.2f}] n={n}"


def by_sampler(trials: pd.DataFrame) -> pd.DataFrame:
    """Matched final errors laid out for pairing: index (dataset, unit, mode, N_poses, N_pixels,
    N_pts), one column per sampler."""
    return matched(trials).pivot_table(index=["dataset", "unit", "mode", *SETTING], columns="sampler",
                                       values="error_pct", observed=True)


def differences(wide: pd.DataFrame, a: str, b: str, mode: str | None = None) -> pd.DataFrame:
    """Per (dataset, unit): the mean over matched cells of error(a) - error(b), in one mode or both.
    ``wide``: :func:`by_sampler`. Columns: dataset, unit, difference."""
    if a not in wide or b not in wide:
        return pd.DataFrame(columns=["dataset", "unit", "difference"])
    diff = (wide[a] - wide[b]).dropna().rename("difference")
    if mode is not None:
        diff = diff[diff.index.get_level_values("mode") == mode]
    return diff.groupby(level=["dataset", "unit"], observed=True).mean().reset_index()


def paired_test(diff: np.ndarray, alternative: str = "two-sided") -> dict:
    """Over replicates (n,): n, how many have a < b, the mean difference with its bootstrap
    interval, the Wilcoxon signed-rank p and the sign-test p (``alternative`` "less": a errs less)."""
    diff = np.asarray(diff, dtype=float)
    nonzero = diff[diff != 0]
    low, high = interval(diff)
    wins = int((diff < 0).sum())
    sign_alternative = {"less": "greater", "greater": "less", "two-sided": "two-sided"}[alternative]
    return {
        "n_replicates": len(diff), "a_lower": wins, "mean_difference_pct": diff.mean() if len(diff) else np.nan,
        "ci95_low_pct": low, "ci95_high_pct": high,
        "p_wilcoxon": stats.wilcoxon(nonzero, alternative=alternative).pvalue if len(nonzero) else np.nan,
        "p_sign": stats.binomtest(wins, len(nonzero), 0.5, alternative=sign_alternative).pvalue if len(nonzero) else np.nan,
    }  # fmt: skip


def against_best(trials: pd.DataFrame, best: str = "MSERrand") -> pd.DataFrame:
    """Per dataset and mode (pixel, patch, both): ``best`` against every other sampler over
    replicates, one-sided (``best`` errs less)."""
    trials = ordered(trials)
    wide = by_sampler(trials)
    rows = []
    others = [s for s in trials["sampler"].cat.categories if s != best and s in set(trials["sampler"])]
    for mode in [*sorted(set(trials["mode"].astype(str))), None]:
        for other in others:
            diff = differences(wide, best, other, mode)
            for dataset, group in diff.groupby("dataset", observed=True):
                rows.append({"dataset": dataset, "mode": mode or "both", "against": other,
                             **paired_test(group["difference"].to_numpy(), "less")})
    columns = ["dataset", "mode", "against", "n_replicates", "a_lower", "mean_difference_pct", "ci95_low_pct",
               "ci95_high_pct", "p_wilcoxon", "p_sign"]
    data = pd.DataFrame(rows, columns=columns)
    return data.sort_values(["dataset", "mode", "against"], kind="stable", key=_paper_key).reset_index(drop=True)


def _paper_key(column: pd.Series) -> pd.Series:
    """Sort key: datasets and samplers in the paper's order, modes pixel, patch, both."""
    if column.name in ("dataset", "against"):
        name = "sampler" if column.name == "against" else "dataset"
        frame = ordered(pd.DataFrame({name: column.astype(str)}))
        return frame[name].cat.codes
    if column.name == "mode":
        return column.map({"pixel": 0, "patch": 1, "both": 2}).fillna(3)
    return column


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


def sampler_pairs(trials: pd.DataFrame) -> pd.DataFrame:
    """Per dataset, every pair of samplers (both modes), two-sided over replicates, with
    Holm-adjusted p-values over the pairs of the dataset."""
    trials = ordered(trials)
    present = [s for s in trials["sampler"].cat.categories if s in set(trials["sampler"])]
    wide = by_sampler(trials)
    rows = []
    for a, b in combinations(present, 2):
        for dataset, group in differences(wide, a, b).groupby("dataset", observed=True):
            rows.append({"dataset": dataset, "sampler_a": a, "sampler_b": b,
                         **paired_test(group["difference"].to_numpy())})
    columns = ["dataset", "sampler_a", "sampler_b", "n_replicates", "a_lower", "mean_difference_pct", "ci95_low_pct",
               "ci95_high_pct", "p_wilcoxon", "p_sign"]
    data = pd.DataFrame(rows, columns=columns)
    data["p_holm"] = np.nan
    for _, group in data.groupby("dataset", observed=True):
        tested = group["p_wilcoxon"].notna()
        data.loc[group.index[tested], "p_holm"] = holm(group.loc[tested, "p_wilcoxon"].to_numpy())
    return data.sort_values("dataset", kind="stable", key=_paper_key).reset_index(drop=True)


def holm(p_values: np.ndarray) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values (step-down: the k-th smallest times m - k + 1, monotone)."""
    p = np.asarray(p_values, dtype=float)
    order = np.argsort(p)
    scaled = (len(p) - np.arange(len(p))) * p[order]
    adjusted = np.empty_like(p)
    adjusted[order] = np.minimum(1.0, np.maximum.accumulate(scaled))
    return adjusted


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
    data = data.iloc[_unit_order(data)].reset_index(drop=True)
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


def _unit_order(data: pd.DataFrame) -> np.ndarray:
    """Row order: datasets in the paper's order, then units by their numbers."""
    numbers = data["unit"].astype(str).str.findall(r"\d+").map(lambda parts: tuple(int(p) for p in parts))
    codes = ordered(data[["dataset"]].astype(str))["dataset"].cat.codes
    return np.lexsort((numbers.map(lambda n: n[-1] if n else 0), numbers.map(lambda n: n[0] if n else 0), codes))


def rank_agreement(trials: pd.DataFrame, reference: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per dataset: Spearman between our and the paper's (mode, sampler) mean errors, with its
    bootstrap interval over replicates, the median per-replicate Spearman and n.

    ``reference``: the paper's table, columns mode, sampler, dataset, mean_error_pct.
    """
    means = unit_means(trials)
    rows = []
    for dataset, group in means.groupby("dataset", observed=True):
        wide = group.pivot_table(index="unit", columns=["mode", "sampler"], values="error_pct", observed=True)
        paper = reference[reference["dataset"] == str(dataset)].set_index(["mode", "sampler"])["mean_error_pct"]
        arms = [arm for arm in wide.columns if (str(arm[0]), str(arm[1])) in paper.index]
        if len(arms) < 3:
            continue
        values = wide[arms].dropna().to_numpy()  # (replicates, arms)
        target = np.array([paper[(str(m), str(s))] for m, s in arms])
        rng = np.random.default_rng(seed)
        draws = values[rng.integers(len(values), size=(N_RESAMPLES, len(values)))].mean(axis=1)  # (B, arms)
        low, high = np.nanpercentile(spearman_rows(draws, target), [2.5, 97.5]) if len(values) > 1 else (np.nan, np.nan)
        per_unit = spearman_rows(values, target)
        rows.append({"dataset": dataset, "n_replicates": len(values), "n_cells": len(arms),
                     "spearman_rho": spearman(values.mean(axis=0), target), "ci95_low": low, "ci95_high": high,
                     "median_replicate_rho": float(np.nanmedian(per_unit)),
                     "replicates_rho_above_half": int(np.sum(np.asarray(per_unit) > 0.5))})
    return pd.DataFrame(rows, columns=["dataset", "n_replicates", "n_cells", "spearman_rho", "ci95_low", "ci95_high",
                                       "median_replicate_rho", "replicates_rho_above_half"])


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


def variance_components(trials: pd.DataFrame) -> pd.DataFrame:
    """Per dataset: the share of the final error's sum of squares that lies between query views,
    between starts of one view, between settings (mode, sampler, N_poses, N_pixels, N_pts) and in
    their interaction (the rest), over the matched trials. Columns: dataset, n_replicates,
    n_views, view, start, setting, residual (shares summing to 1)."""
    data = matched(trials)
    rows = []
    setting = ["mode", "sampler", *SETTING]
    for dataset, group in data.groupby("dataset", observed=True):
        error = group["error_pct"].to_numpy(dtype=float)
        grand = error.mean()
        total = ((error - grand) ** 2).sum()
        view_mean = group.groupby("query_view")["error_pct"].transform("mean").to_numpy()
        unit_mean = group.groupby("unit")["error_pct"].transform("mean").to_numpy()
        setting_mean = group.groupby(setting, observed=True)["error_pct"].transform("mean").to_numpy()
        parts = {"view": ((view_mean - grand) ** 2).sum(), "start": ((unit_mean - view_mean) ** 2).sum(),
                 "setting": ((setting_mean - grand) ** 2).sum()}
        parts["residual"] = total - sum(parts.values())
        rows.append({"dataset": dataset, "n_replicates": group["unit"].nunique(), "n_views": group["query_view"].nunique(),
                     **{k: v / total if total > 0 else np.nan for k, v in parts.items()}})
    return pd.DataFrame(rows, columns=["dataset", "n_replicates", "n_views", "view", "start", "setting", "residual"])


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


def convergence_by_replicate(trials: pd.DataFrame, iterations: pd.DataFrame) -> pd.DataFrame:
    """Per (dataset, unit): its view, the mean error after the first iteration (the start) and at
    the end, and the shares of its trials that end below the start and at ≤ 10%."""
    data = matched(trials)
    first = iterations[iterations["iteration"] == 1].set_index("trial_id")["error_pct"]
    data = data.assign(start_error_pct=data["trial_id"].map(first))
    groups = data.groupby(["dataset", "unit"], observed=True)
    rows = groups.agg(query_view=("query_view", "first"), n_trials=("error_pct", "size"),
                      start_error_pct=("start_error_pct", "mean"), final_error_pct=("error_pct", "mean"))
    rows["improved_share"] = groups.apply(lambda g: float((g["error_pct"] < g["start_error_pct"]).mean()),
                                          include_groups=False)
    rows["converged_share"] = groups.apply(lambda g: float((g["error_pct"] <= TEN_PERCENT).mean()), include_groups=False)
    rows = rows.reset_index()
    return rows.iloc[_unit_order(rows)].reset_index(drop=True)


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


def spearman_rows(rows: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Spearman correlation of each row of ``rows`` (B, k) with ``target`` (k,): (B,), NaN for a
    constant row."""
    ranks = stats.rankdata(rows, axis=1)
    ranks = ranks - ranks.mean(axis=1, keepdims=True)
    reference = stats.rankdata(target) - stats.rankdata(target).mean()
    norm = np.sqrt((ranks ** 2).sum(axis=1) * (reference ** 2).sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, ranks @ reference / norm, np.nan)


def spearman(a, b) -> float:
    """Spearman correlation of two equal-length sequences; NaN with fewer than 3 values or a constant one."""
    if len(a) < 3:
        return np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.ConstantInputWarning)
        return float(stats.spearmanr(a, b).statistic)
