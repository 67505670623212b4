"""The reproduction's three unexplained gaps, per field of the field ladder (REPRODUCTION.md, "Does
the conclusion depend on the field?")::

    python benchmarks/field_gaps.py reproduction/field_ladder/reduced/baseline reproduction/field_ladder/reduced/steps_30 ...

Per results folder (one field per dataset) and dataset it prints the field's recorded test PSNRs
(marched / 16 points; a folder without them, such as the replicates' 10-minute fields, shows
``recorded_psnr`` from experiments/field_ladder.yaml) and, beside the paper's:
- the mean final error (%) of rand, MSER and MSERrand per mode (the paper's Table 1 cells);
- at 100 px and 45 poses (the paper's Table 2), the translation and rotation errors (%) averaged
  over the 12 sampler x mode cells, and ORB's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from orchestrator.report.compare import REFERENCE
from orchestrator.report.results import read_results
from orchestrator.sensitivity import field_psnr, load_plan

SAMPLERS = ["rand", "MSER", "MSERrand"]
PLAN = Path(__file__).resolve().parents[1] / "experiments" / "field_ladder.yaml"


def paper(name: str) -> pd.DataFrame:
    return pd.read_csv(REFERENCE / name)


def field_label(trials: pd.DataFrame, dataset: str, folder: str) -> str:
    """The field's PSNRs as the trials recorded them, else the plan's recorded_psnr for the variant
    named like the folder (sensitivity.field_psnr)."""
    variants = {v["name"]: v for v in load_plan(PLAN)["variants"]}
    recorded = variants.get(Path(folder).name, {}).get("recorded_psnr", {}).get(dataset)
    psnr = field_psnr(trials, recorded)
    return f"{psnr['field_psnr_marched']:.1f} / {psnr['field_psnr_16pts']:.1f} dB" if psnr else "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folders", nargs="+")
    args = parser.parse_args()
    mean_error, te_re = paper("paper_table_mean_error.csv"), paper("paper_table_te_re_100px_45poses.csv")
    for folder in args.folders:
        trials = read_results(folder).trials
        trials = trials[trials["status"] == "ok"]
        for dataset, rows in trials.groupby("dataset"):
            print(f"{folder} {dataset}: field {field_label(rows, dataset, folder)}, {len(rows)} trials")
            ours = rows.groupby(["mode", "sampler"])["error_pct"].mean()
            theirs = mean_error[mean_error["dataset"] == dataset].set_index(["mode", "sampler"])["mean_error_pct"]
            for mode in ("pixel", "patch"):
                print(f"  {mode} mean error %: " + ", ".join(
                    f"{s} {ours[(mode, s)]:.1f} (paper {theirs[(mode, s)]:.1f})" for s in SAMPLERS))
            table2 = rows[(rows["n_pixels"] == 100) & (rows["n_poses"] == 45)]
            cells = table2.groupby(["mode", "sampler"])[["translation_error_pct", "rotation_error_pct"]].mean()
            reference = te_re[te_re["dataset"] == dataset].set_index(["mode", "sampler"])
            orb = [("pixel", "ORB"), ("patch", "ORB")]
            print(f"  100 px / 45 poses ({len(table2)} trials): TE {cells['translation_error_pct'].mean():.1f} "
                  f"(paper {reference['translation_error_pct'].mean():.1f}), RE {cells['rotation_error_pct'].mean():.1f} "
                  f"(paper {reference['rotation_error_pct'].mean():.1f}); ORB TE / RE "
                  f"{cells.loc[orb, 'translation_error_pct'].mean():.1f} / {cells.loc[orb, 'rotation_error_pct'].mean():.1f} "
                  f"(paper {reference.loc[orb, 'translation_error_pct'].mean():.1f} / "
                  f"{reference.loc[orb, 'rotation_error_pct'].mean():.1f})")


if __name__ == "__main__":
    main()
