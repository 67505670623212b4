"""The paper's three tables from trial rows: mean error (tab:error), TE/RE (tab:TE_RE) and
forward passes to <= 10% error (tab:forward_pass).

Each `*_data` function returns one row per (mode, sampler, dataset) with trials, in the columns
of the matching `orchestrator/reference/` CSV plus `n_trials`; each `*_table` lays it out as the
paper does (rows mode x sampler, columns datasets) with the best cell per column and mode bold.
"""

from __future__ import annotations

import pandas as pd
from scipy import stats

from orchestrator.report import replicate_statistics
from orchestrator.report.order import KEYS, ordered
from orchestrator.report.replicate_tables import format_interval
from orchestrator.report.table import MISSING, NONE_REACHED, Table

METRICS = {
    "translation_error_pct": "Translation error (%)",
    "rotation_error_pct": "Rotation error (%)",
}


def mean_error_data(trials: pd.DataFrame) -> pd.DataFrame:
    """Mean final error per (mode, sampler, dataset), with its 95% interval over independent
    replicates (``replicate_statistics.mean_error_data``: ci95_low_pct, ci95_high_pct, n_replicates) and,
    for the comparison with the paper only, the paper's own Student-t half-width over trials
    (``paper_t_ci95_halfwidth_pct``: it counts every trial as independent)."""
    groups = ordered(trials).groupby(KEYS, observed=True)["error_pct"]
    data = groups.agg(mean_error_pct="mean", sem="sem", n_trials="count").reset_index()
    data["paper_t_ci95_halfwidth_pct"] = data.pop("sem") * stats.t.ppf(0.975, data["n_trials"] - 1)
    over_replicates = replicate_statistics.mean_error_data(trials).drop(columns="mean_error_pct")
    over_replicates = over_replicates.astype({k: str for k in KEYS})
    data = data.astype({k: str for k in KEYS}).merge(over_replicates, on=KEYS, how="left")
    return ordered(data)


def te_re_data(trials: pd.DataFrame, n_pixels: int, n_poses: int) -> pd.DataFrame:
    """Mean translation and rotation error of the trials with these N_pixels and N_poses."""
    chosen = trials[(trials["n_pixels"] == n_pixels) & (trials["n_poses"] == n_poses)]
    groups = ordered(chosen).groupby(KEYS, observed=True)
    data = groups[list(METRICS)].mean()
    data["n_trials"] = groups.size()
    return data.reset_index()


def forward_pass_data(trials: pd.DataFrame) -> pd.DataFrame:
    """Fewest forward passes with which any trial reached <= 10% error (NaN where none did), and
    the N_poses, N_pixels and N_pts of the trial that did it."""
    trials = ordered(trials)
    groups = trials.groupby(KEYS, observed=True)["forward_passes_to_10pct"]
    data = groups.agg(forward_passes="min", n_trials="size", n_reached="count").reset_index()
    fastest = trials.dropna(subset="forward_passes_to_10pct").sort_values("forward_passes_to_10pct", kind="stable")
    fastest = fastest.drop_duplicates(KEYS)[KEYS + ["n_poses", "n_pixels", "n_pts"]]
    counts = ["forward_passes", "n_poses", "n_pixels", "n_pts"]
    return data.merge(fastest, on=KEYS, how="left").astype({c: "Int64" for c in counts})


def mean_error_table(trials: pd.DataFrame) -> Table:
    data = mean_error_data(trials)
    cells = [format_interval(mean, low, high, n) if pd.notna(n) else f"{mean:.2f}"
             for mean, low, high, n in data[["mean_error_pct", "ci95_low_pct", "ci95_high_pct",
                                             "n_replicates"]].itertuples(index=False)]
    return Table(
        name="mean_error",
        title="Average percentage pose error",
        caption=(
            "Mean final pose error (%) over the N_pixels, N_pts, N_poses and replicates present, with its 95% "
            "percentile-bootstrap interval over the n independent replicates (a replicate, or a seed of a grid "
            "without replicates, is one start on one view). Best per dataset and mode in bold."
        ),
        data=data,
        display=_layout(data.assign(cell=cells), "cell"),
        bold=_best(data, "mean_error_pct"),
    )


def te_re_table(trials: pd.DataFrame, n_pixels: int = 100, n_poses: int = 45) -> Table:
    data = te_re_data(trials, n_pixels, n_poses)
    display = pd.concat(
        {label: _layout(data.assign(cell=data[m].map("{:.2f}".format)), "cell") for m, label in METRICS.items()},
        axis=1,
    )
    bold = pd.concat({label: _best(data, m) for m, label in METRICS.items()}, axis=1)
    return Table(
        name="te_re",
        title=f"TE and RE with {n_pixels} pixels and {n_poses} poses",
        caption=(
            f"Mean translation error (% of the dataset's maximum distance) and rotation error "
            f"(% of 180°) of the trials with N_pixels = {n_pixels} and N_poses = {n_poses}, over "
            f"the N_pts and seeds present. Best per dataset and mode in bold."
        ),
        data=data,
        display=display,
        bold=bold,
    )


def forward_pass_table(trials: pd.DataFrame) -> Table:
    data = forward_pass_data(trials)
    cells = data["forward_passes"].map(lambda n: NONE_REACHED if pd.isna(n) else format_count(n))
    return Table(
        name="forward_passes",
        title="Forward passes to achieve ≤ 10% pose error",
        caption=(
            "Fewest network forward passes with which any trial reached ≤ 10% pose error; "
            f"{NONE_REACHED} where no trial did (the CSV names that trial's N_poses, N_pixels, N_pts). "
            "Best per dataset and mode in bold."
        ),
        data=data,
        display=_layout(data.assign(cell=cells), "cell"),
        bold=_best(data, "forward_passes"),
    )


def format_count(n: float) -> str:
    """Forward-pass counts as the paper writes them: 744k, 6.08m."""
    if n >= 1e6:
        return f"{n / 1e6:.2f}m"
    if n >= 1e3:
        return f"{n / 1e3:.0f}k"
    return f"{n:.0f}"


def _layout(data: pd.DataFrame, column: str) -> pd.DataFrame:
    """Rows (mode, sampler), columns datasets; "missing" where a combination has no trials."""
    wide = data.pivot(index=["mode", "sampler"], columns="dataset", values=column)
    wide.columns = wide.columns.astype(str)
    wide.columns.name = None
    return wide.fillna(MISSING)


def _best(data: pd.DataFrame, column: str) -> pd.DataFrame:
    """True at the smallest value per dataset within each mode."""
    wide = data.pivot(index=["mode", "sampler"], columns="dataset", values=column).astype(float)
    wide.columns = wide.columns.astype(str)
    wide.columns.name = None
    return wide.eq(wide.groupby(level="mode", observed=True).transform("min"))
