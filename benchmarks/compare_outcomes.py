"""Two results locations' trials against each other, value for value: how many trials (and iteration
rows) of each outcome column are identical, and the largest difference where they are not.

    python benchmarks/compare_outcomes.py RESULTS_BEFORE RESULTS_AFTER

Trials are matched by trial_id (the same grid launched from two commits: benchmarks/outcome_check.yaml);
NaN equals NaN. It prints a line per column and exits 1 where any value differs or a trial is missing.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import pandas as pd

from orchestrator.storage import ResultStore

TRIAL_COLUMNS = ["error_pct", "translation_error_pct", "rotation_error_pct", "rotation_error_deg", "forward_passes",
                 "points_evaluated", "forward_passes_to_10pct"]
ITERATION_COLUMNS = ["error_pct", "translation_error_pct", "rotation_error_pct", "rotation_error_deg", "best_weight",
                     "cumulative_forward_passes", "cumulative_points_evaluated"]


def differences(before: pd.DataFrame, after: pd.DataFrame, keys: list[str], columns: list[str]) -> tuple[int, dict]:
    """(rows matched, {column: (rows identical, largest |difference|)})."""
    merged = before.merge(after, on=keys, suffixes=("_before", "_after"))
    out = {}
    for column in columns:
        x, y = merged[f"{column}_before"].to_numpy(float), merged[f"{column}_after"].to_numpy(float)
        same = (x == y) | (np.isnan(x) & np.isnan(y))
        out[column] = (int(same.sum()), float(np.nanmax(np.abs(x - y))) if (~same).any() else 0.0)
    return len(merged), out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("before")
    parser.add_argument("after")
    args = parser.parse_args()
    ok = True
    stores = ResultStore(args.before), ResultStore(args.after)
    for kind, keys, columns in (("trials", ["trial_id"], TRIAL_COLUMNS),
                                ("iterations", ["trial_id", "iteration"], ITERATION_COLUMNS)):
        before, after = (store.trials() if kind == "trials" else store.iterations() for store in stores)
        matched, columns_out = differences(before, after, keys, columns)
        print(f"{kind}: {len(before)} before, {len(after)} after, {matched} matched")
        ok &= matched == len(before) == len(after)
        for column, (same, largest) in columns_out.items():
            print(f"  {column}: {same} of {matched} identical" + (f", largest difference {largest:.3g}" if same < matched else ""))
            ok &= same == matched
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
