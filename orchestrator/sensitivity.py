"""How much the study's outcome depends on each of the paper's ambiguous choices.

    python -m orchestrator.sensitivity experiments/sensitivity.yaml --data-root ../shared/datasets [--only NAME ...]

The file names a base grid and its variants; each variant is the base grid with TrialConfig
settings added to some of its datasets (``datasets[i].trial``), and optionally its own samplers,
modes, iteration count or field training settings (``train``, added to each of its datasets' own
``train`` settings, which come after the grid's ``field.train``: so the variant trains and runs on
fields of its own)::

    base: sensitivity_base.yaml          # relative to this file
    results: results/sensitivity
    variants:
      - {name: baseline}
      - {name: weighted, note: "...", trial: {resampling: weighted}}
      - {name: spread_15deg, datasets: [fern], trial: {init_rotation_deg: 15.0, init_translation: 0.3}}
      - {name: ssim, modes: [patch], trial: {error_metric: ssim}}
      - {name: minutes_2.5, train: {minutes: 2.5}}
      - {name: old, recorded_psnr: {lego: {marched: 24.1, n_pts_16: 17.4}}}  # trials from before field_test_psnr

Every variant is launched (``orchestrator.launch``, so it resumes and reuses trained fields) into
``<results>/<name>/``; then ``<results>/report.md`` (and ``sensitivity.csv``) gives, per dataset
and variant: the mean final error of every sampler x mode, the mean over them, the Spearman rank
agreement of those cells with the paper's mean-error table, and the one-sided paired Wilcoxon
p-value of MSERrand erring less than ORB on matched cells (and the same against rand), and the test
PSNRs of the variant's fields; where a dataset has two or more fields, ``field_quality.png`` plots
the rank agreement and the mean errors against those PSNRs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from nerfloc_core.localise import TEN_PERCENT
from nerfloc_core.logs import level_flags, log as logger, setup
from orchestrator.cli import sensitivity_parser
from orchestrator.grid import GridError
from orchestrator.report.compare import QUANTITIES, paired
from orchestrator.report.order import ordered
from orchestrator.report.paper_tables import mean_error_data
from orchestrator.report.replicate_statistics import by_sampler, differences, paired_test, spearman
from orchestrator.report.results import read_results


def load_plan(path: Path) -> dict:
    """The sensitivity file, checked: a base grid that exists and variants with distinct names."""
    try:
        plan = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise GridError(f"{path}: cannot read: {error}") from error
    if not isinstance(plan, dict) or not {"base", "variants"} <= set(plan):
        raise GridError(f"{path}: needs 'base' (a grid file) and 'variants' (a list)")
    names = [v.get("name") for v in plan["variants"]]
    if any(not isinstance(n, str) or not n for n in names) or len(set(names)) != len(names):
        raise GridError(f"{path}: every variant needs a distinct 'name', got {names}")
    for variant in plan["variants"]:
        unknown = set(variant) - {"name", "note", "datasets", "samplers", "modes", "trial", "iterations", "train",
                              "recorded_psnr"}
        if unknown:
            raise GridError(f"{path}: variant {variant['name']!r}: unknown keys {sorted(unknown)}")
    plan["base"] = str((path.parent / plan["base"]).resolve())
    return plan


def variant_grid(base: dict, variant: dict) -> dict:
    """The base grid (raw YAML mapping) with the variant's datasets, samplers, modes, iterations, trial
    settings and field training settings."""
    grid = {**base, "name": f"{base['name']}-{variant['name']}"}
    chosen = variant.get("datasets")
    datasets = [d for d in base["datasets"] if chosen is None or d["name"] in chosen]
    grid["datasets"] = [{**d, "trial": {**d.get("trial", {}), **variant.get("trial", {})},
                         **({"train": {**d.get("train", {}), **variant["train"]}} if "train" in variant else {})}
                        for d in datasets]
    for key in ("samplers", "modes", "iterations"):
        if key in variant:
            grid[key] = variant[key]
    return grid


def launch(grid: dict, folder: Path, extra: list[str]) -> int:
    """Run one variant's grid with orchestrator.launch (at this command's -v/-q) into ``folder``;
    returns its exit code."""
    folder.mkdir(parents=True, exist_ok=True)
    grid_file = folder.parent / f"{folder.name}.grid.yaml"  # (with_suffix would cut a name like elite_0.4)
    grid_file.write_text(yaml.safe_dump(grid, sort_keys=False))
    command = [sys.executable, "-m", "orchestrator.launch", str(grid_file), "--results", str(folder),
               "--no-aggregate", "--no-progress", *level_flags(), *extra]
    logger.info("$ " + " ".join(command))
    return subprocess.call(command)


def variant_rows(name: str, trials: pd.DataFrame, recorded_psnr: dict | None = None) -> list[dict]:
    """One row per dataset: the variant's cell means, their mean, rank agreement, MSERrand vs ORB and
    vs rand, and its field's test PSNRs (``field_psnr``; ``recorded_psnr``: dataset -> PSNRs, for
    trials written before trials recorded them)."""
    rows = []
    cells = mean_error_data(trials)
    quantity = next(q for q in QUANTITIES if q.name == "mean_error")
    compared = paired(cells, quantity)
    for dataset, group in trials.groupby("dataset", observed=True):
        ours = compared[(compared["dataset"] == dataset) & (compared["n_trials"] > 0)]
        row = {"variant": name, "dataset": dataset, "trials": len(group),
               "mean_error_pct": group["error_pct"].mean(),
               "converged_share": float((group["error_pct"] <= TEN_PERCENT).mean()),
               "spearman_vs_paper": spearman(ours["ours"], ours["paper"]), "cells": len(ours)}
        row |= {f"{mode} {sampler}": value for mode, sampler, value in
                cells[cells["dataset"] == dataset][["mode", "sampler", "mean_error_pct"]].itertuples(index=False)}
        row |= mser_rand_beats_orb(group)
        row |= mser_rand_against(group, "rand")
        row |= field_psnr(group, (recorded_psnr or {}).get(str(dataset)))
        rows.append(row)
    return rows


def mser_rand_beats_orb(trials: pd.DataFrame) -> dict:
    """MSERrand against ORB over replicates (each seed or replicate one start on one view): their
    number, in how many MSERrand errs less on average over its matched cells, and the one-sided
    Wilcoxon signed-rank p-value of MSERrand erring less."""
    diff = differences(by_sampler(trials), "MSERrand", "ORB")["difference"].to_numpy()
    if not len(diff):
        return {"replicates": 0, "MSERrand_lower_in": 0, "p_MSERrand_below_ORB": np.nan}
    test = paired_test(diff, "less")
    return {"replicates": test["n_replicates"], "MSERrand_lower_in": test["a_lower"],
            "p_MSERrand_below_ORB": test["p_wilcoxon"]}


def mser_rand_against(trials: pd.DataFrame, other: str) -> dict:
    """MSERrand against ``other`` over replicates: the mean difference of their errors over matched
    cells (percentage points, negative: MSERrand errs less) and the one-sided Wilcoxon p of MSERrand
    erring less."""
    diff = differences(by_sampler(trials), "MSERrand", other)["difference"].to_numpy()
    test = paired_test(diff, "less") if len(diff) else {"mean_difference_pct": np.nan, "p_wilcoxon": np.nan}
    return {f"MSERrand_minus_{other}": test["mean_difference_pct"], f"p_MSERrand_below_{other}": test["p_wilcoxon"]}


def field_psnr(trials: pd.DataFrame, recorded: dict | None) -> dict:
    """The test PSNRs (dB) of the field the trials ran in, marched and at 16 points: as the trials
    recorded them (``field_test_psnr``), else ``recorded`` (``{"marched": .., "n_pts_16": ..}``),
    else none (an exact field, or trials that recorded nothing)."""
    values = trials["field_test_psnr"].dropna().unique() if "field_test_psnr" in trials else []
    if len(values) > 1:
        raise ValueError(f"the trials of one variant and dataset ran in {len(values)} fields: {sorted(values)}")
    psnr = json.loads(values[0]) if len(values) else dict(recorded or {})
    marched = next((v for k, v in psnr.items() if k.startswith("marched")), None)
    if marched is None and not psnr.get("n_pts_16"):
        return {}
    return {"field_psnr_marched": marched, "field_psnr_16pts": psnr.get("n_pts_16")}


def field_quality_figure(table: pd.DataFrame, path: Path) -> bool:
    """Rank agreement with the paper, and MSERrand's and ORB's mean errors, against the field's
    test PSNR at 16 points and marched, one line per dataset; written to ``path`` where some
    dataset has two or more fields with a PSNR. Returns whether it was written."""
    if "field_psnr_16pts" not in table:
        return False
    known = table.dropna(subset=["field_psnr_16pts"])
    datasets = [d for d, rows in known.groupby("dataset") if len(rows) >= 2]
    if not datasets:
        return False
    from matplotlib.figure import Figure

    figure = Figure(figsize=(11, 3.4), layout="constrained")
    axes = figure.subplots(1, 3)
    for dataset in datasets:
        rows = known[known["dataset"] == dataset].sort_values("field_psnr_16pts")
        for ax, x in zip(axes[:2], ("field_psnr_16pts", "field_psnr_marched")):
            line, = ax.plot(rows[x], rows["spearman_vs_paper"], "o-", label=dataset)
            for _, row in rows.iterrows():
                ax.annotate(row["variant"], (row[x], row["spearman_vs_paper"]), fontsize=6,
                            textcoords="offset points", xytext=(3, 3))
        for sampler, style in (("MSERrand", "o-"), ("ORB", "s--")):
            cells = [c for c in rows if c.endswith(f" {sampler}")]
            axes[2].plot(rows["field_psnr_16pts"], rows[cells].mean(axis=1), style, color=line.get_color(),
                         label=f"{dataset} {sampler}")
    axes[0].set(xlabel="field PSNR at 16 points (dB)", ylabel="Spearman with the paper (mean error)")
    axes[1].set(xlabel="field PSNR marched (dB)", ylabel="Spearman with the paper (mean error)")
    axes[2].set(xlabel="field PSNR at 16 points (dB)", ylabel="mean final error (%), both modes")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    figure.savefig(path, dpi=120)
    return True


def with_baseline_cells(trials: pd.DataFrame, baseline: pd.DataFrame | None) -> pd.DataFrame:
    """A variant's trials plus the baseline's for the (sampler, mode) cells the variant did not run
    (so a variant of some samplers or modes is judged on the whole table)."""
    if baseline is None:
        return trials
    own = pd.MultiIndex.from_frame(trials[["sampler", "mode"]].astype(str).drop_duplicates())
    cells = pd.MultiIndex.from_frame(baseline[["sampler", "mode"]].astype(str))
    missing = baseline[baseline["dataset"].isin(trials["dataset"].unique()) & ~cells.isin(own)]
    return ordered(pd.concat([trials, missing], ignore_index=True))


def report(plan: dict, results: Path) -> pd.DataFrame:
    """The sensitivity table of every variant with results, written as CSV and Markdown. A variant
    of some samplers or modes is shown with the baseline variant's cells for the others."""
    rows, notes = [], []
    baseline = None
    if (results / "baseline" / "trials").is_dir():
        baseline = ordered(read_results(results / "baseline").trials)
    for variant in plan["variants"]:
        folder = results / variant["name"]
        if not (folder / "trials").is_dir():
            continue
        trials = ordered(read_results(folder).trials)
        if len(trials):
            own = trials.groupby("dataset", observed=True).size()  # the variant's own trials per dataset
            if "samplers" in variant or "modes" in variant:
                trials = with_baseline_cells(trials, baseline)
            rows += [row | {"trials": int(own[row["dataset"]])}
                     for row in variant_rows(variant["name"], trials, variant.get("recorded_psnr"))]
            notes.append(f"- **{variant['name']}**: {variant.get('note', '')} "
                         f"(settings {variant.get('trial', {})}, datasets {variant.get('datasets', 'all')})")
    table = pd.DataFrame(rows)
    table.to_csv(results / "sensitivity.csv", index=False)
    shown = table.copy()
    for column in shown.columns:
        if shown[column].dtype.kind == "f":
            shown[column] = shown[column].map(lambda v: "" if pd.isna(v) else f"{v:.3g}")
    text = ["# Sensitivity of the results to the paper's ambiguous choices", "",
            "Mean final error (%) per sampler and mode; `spearman_vs_paper`: rank agreement of those cells "
            "with the paper's mean-error table (which aggregates over all settings); `converged_share`: trials ending "
            "at <= 10% error; `replicates`: independent "
            "starts (seeds) of the variant, `MSERrand_lower_in`: in how many of them MSERrand erred less than ORB "
            "over its matched cells, `p_MSERrand_below_ORB`: one-sided Wilcoxon signed-rank test over those "
            "replicates (with 5 of them, p cannot go below 0.031); `MSERrand_minus_rand`, `p_MSERrand_below_rand`: "
            "MSERrand's error less rand's over matched cells, averaged over replicates (points), and the same test. "
            "A variant of some samplers or modes only is "
            "shown with the baseline's cells for the others.", "", shown.to_markdown(index=False), "",
            "Variants:", *notes, ""]
    if field_quality_figure(table, results / "field_quality.png"):
        text[2:2] = ["`field_psnr_marched`, `field_psnr_16pts`: the test PSNR (dB) of the variant's field, marched "
                     "and rendered with 16 uniform samples; `field_quality.png` plots the rank agreement and the mean "
                     "errors against them.", ""]
    (results / "report.md").write_text("\n".join(text))
    return table


def main(argv: list[str] | None = None) -> int:
    args = sensitivity_parser().parse_args(argv)
    setup(args)
    try:
        plan = load_plan(Path(args.plan))
    except GridError as error:
        logger.error(f"error: {error}")
        return 2
    results = Path(args.results or plan.get("results", "results/sensitivity"))
    base = yaml.safe_load(Path(plan["base"]).read_text())
    extra = [f"--{k.replace('_', '-')}={v}" for k, v in vars(args).items() if k in ("data_root", "workers") and v]
    extra += [f"--set={override}" for override in args.set]
    failed = []
    for variant in plan["variants"] if not args.report_only else []:
        if args.only and variant["name"] not in args.only:
            continue
        if launch(variant_grid(base, variant), results / variant["name"], extra) != 0:
            failed.append(variant["name"])
    table = report(plan, results)
    logger.info(f"report: {results / 'report.md'} ({len(table)} rows)")
    if failed:
        logger.error(f"error: variants whose launch failed: {failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
