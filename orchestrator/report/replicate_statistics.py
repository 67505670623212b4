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

The report's tables of these are :mod:`orchestrator.report.replicate_tables`.
"""

from __future__ import annotations

import warnings
from itertools import combinations

import numpy as np
import pandas as pd
from scipy import stats

from nerfloc_core.localise import TEN_PERCENT
from orchestrator.report.order import KEYS, ordered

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


def unit_order(data: pd.DataFrame) -> np.ndarray:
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
    return rows.iloc[unit_order(rows)].reset_index(drop=True)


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
