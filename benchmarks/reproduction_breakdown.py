"""The reproduction's mean errors broken down by N_poses, and the report's trial-weighted means beside
cell-weighted ones (REPRODUCTION.md, "Where we differ")::

    python benchmarks/reproduction_breakdown.py reproduction/results [--from-poses 30]

Per dataset it prints: the mean final error (%) per (mode, sampler) at each N_poses value, over the
N_pixels, N_pts and seeds present, with the seeds each N_poses value has; each sampler's mean over both
modes at each N_poses value; the mean per (mode, sampler) over N_poses >= ``--from-poses``; and the
mean error table's means (every trial one weight, as ``orchestrator.aggregate`` makes them) beside
means that weigh every cell (N_poses, N_pixels, N_pts) once, its seeds averaged first, with the
Spearman correlation of each against the paper's Table 1 (they differ where cells have unequal seeds).
"""

from __future__ import annotations

import argparse

import pandas as pd
from scipy import stats

from orchestrator.report.compare import REFERENCE
from orchestrator.report.order import KEYS, ordered
from orchestrator.report.results import read_results

CELL = ["n_poses", "n_pixels", "n_pts"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("results", help="results location")
    parser.add_argument("--from-poses", type=int, default=30, help="the N_poses from which the last mean is taken")
    args = parser.parse_args()
    trials = ordered(read_results(args.results).trials)
    paper = pd.read_csv(REFERENCE / "paper_table_mean_error.csv").set_index(KEYS)["mean_error_pct"]
    pd.set_option("display.width", 200)
    for dataset, rows in trials.groupby("dataset", observed=True):
        print(f"\n## {dataset}\n\nseeds per N_poses: "
              + ", ".join(f"{n}: {sorted(map(int, s))}" for n, s in rows.groupby("n_poses")["seed"].unique().items()))
        by_poses = rows.groupby(["mode", "sampler", "n_poses"], observed=True)["error_pct"].mean().unstack()
        print(f"\nmean error (%) per N_poses\n\n{by_poses.round(1).to_string()}")
        sampler = rows.groupby(["sampler", "n_poses"], observed=True)["error_pct"].mean().unstack()
        print(f"\nmean error (%) per N_poses, both modes\n\n{sampler.round(2).to_string()}")
        late = rows[rows["n_poses"] >= args.from_poses].groupby(["mode", "sampler"], observed=True)["error_pct"].mean()
        print(f"\nmean error (%) from N_poses {args.from_poses} on\n\n{late.round(1).unstack('mode').to_string()}")
        weighted = pd.DataFrame({
            "trials": rows.groupby(["mode", "sampler"], observed=True)["error_pct"].mean(),
            "cells": rows.groupby(["mode", "sampler"] + CELL, observed=True)["error_pct"].mean()
            .groupby(["mode", "sampler"], observed=True).mean(),
        })  # fmt: skip
        weighted["paper"] = [paper.get((mode, sampler, dataset)) for mode, sampler in weighted.index]
        weighted = weighted.dropna()
        rho = {c: stats.spearmanr(weighted[c], weighted["paper"]).statistic for c in ("trials", "cells")}
        print(f"\nmean error (%), every trial one weight / every cell one weight\n\n{weighted.round(2).to_string()}\n\n"
              f"largest difference {(weighted['trials'] - weighted['cells']).abs().max():.2f} points; Spearman "
              f"against the paper: trials {rho['trials']:+.2f}, cells {rho['cells']:+.2f}")


if __name__ == "__main__":
    main()
