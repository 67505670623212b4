"""The samplers and resamplers beyond the paper beside MSERrand with the paper's resamplers.

Reads the results of ``experiments/beyond_samplers.yaml`` and ``experiments/beyond_resamplers.yaml``
(or any results locations) and prints one Markdown table per dataset: per (sampler, resampler),
the trials, the mean final error with its 95% Student-t half-width, the median, the forward
passes per trial (the paper's count), the field evaluations made (empty space skipped), and the
mean forward passes to <= 10% error over the trials that got there (how many did)::

    python benchmarks/beyond_table.py results/beyond_samplers results/beyond_resamplers
"""

from __future__ import annotations

import argparse

import pandas as pd
from scipy import stats

from orchestrator.report.order import ordered, resamplers
from orchestrator.report.results import read_results


def rows(trials: pd.DataFrame) -> pd.DataFrame:
    """One row per (dataset, sampler, resampler): the figures above."""
    trials = ordered(trials.assign(resampler=resamplers(trials)).drop_duplicates("trial_id"))
    groups = trials.groupby(["dataset", "sampler", "resampler"], observed=True, sort=False)
    data = groups.agg(trials=("error_pct", "size"), mean=("error_pct", "mean"), sem=("error_pct", "sem"),
                      median=("error_pct", "median"), forward_passes=("forward_passes", "mean"),
                      evaluated=("points_evaluated", "mean"), to_10pct=("forward_passes_to_10pct", "mean"),
                      reached=("forward_passes_to_10pct", "count"))
    data["ci95"] = data.pop("sem") * stats.t.ppf(0.975, data["trials"] - 1)
    return data.reset_index().sort_values(["dataset", "sampler"], kind="stable")


def markdown(data: pd.DataFrame) -> str:
    lines = ["| sampler | resampler | trials | mean error (%) | median (%) | forward passes | field evaluations "
             "| forward passes to ≤ 10% (trials) |", "|---|---|---|---|---|---|---|---|"]
    for r in data.itertuples():
        reached = "never" if r.reached == 0 else f"{r.to_10pct:.3g} ({r.reached})"
        lines.append(f"| {r.sampler} | {r.resampler} | {r.trials} | {r.mean:.2f} ± {r.ci95:.2f} | {r.median:.2f} "
                     f"| {r.forward_passes:.3g} | {r.evaluated:.3g} | {reached} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("results", nargs="+", help="results locations")
    args = parser.parse_args()
    data = rows(pd.concat([read_results(location).trials for location in args.results], ignore_index=True))
    for dataset, table in data.groupby("dataset", observed=True, sort=False):
        print(f"\n{dataset}\n\n{markdown(table)}")


if __name__ == "__main__":
    main()
