"""orchestrator.sensitivity: variant grids, a real launch of two variants, the report's statistics."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import yaml

from orchestrator.grid import GridError, expand, field_key, load_grid
from orchestrator.sensitivity import load_plan, main, report, variant_grid

from orchestrator.report.results import read_results
from synthetic_results import trial_rows, write_results

SMALL = {"splits": ["test"], "resolution": 32}
BASE = {"name": "base", "datasets": [{"name": "procedural", "format": "procedural", "options": {**SMALL, "n_test": 2}},
                                     {"name": "procedural_forward", "format": "procedural", "options": SMALL}],
        "samplers": ["ORB", "MSERrand"], "modes": ["pixel"], "n_poses": [6], "n_pixels": [40], "n_pts": [8],
        "seeds": [0, 1], "iterations": 3, "field": {"type": "procedural"}, "mlflow": {"enabled": False},
        "resources": {"num_cpus": 1, "num_gpus": 0}}


def write_plan(tmp_path: Path, variants: list) -> Path:
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(BASE))
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump({"base": "base.yaml", "results": str(tmp_path / "out"), "variants": variants}))
    return plan


def test_a_variant_sets_its_trial_settings_on_its_datasets_only(tmp_path):
    grid = variant_grid(BASE, {"name": "wide", "datasets": ["procedural_forward"], "samplers": ["ORB"],
                               "trial": {"init_rotation_deg": 15.0}})
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump(grid))
    trials = expand(load_grid(path))
    assert {t.params["dataset"] for t in trials} == {"procedural_forward"}
    assert {t.params["sampler"] for t in trials} == {"ORB"}
    assert all(t.params["init_rotation_deg"] == 15.0 for t in trials)


@pytest.mark.parametrize("variants", [[{"name": "a"}, {"name": "a"}], [{"note": "x"}], [{"name": "a", "trail": {}}]])
def test_bad_plans_are_refused(tmp_path, variants):
    with pytest.raises(GridError):
        load_plan(write_plan(tmp_path, variants))


def test_the_report_gives_cell_means_rank_agreement_and_the_paired_test(tmp_path):
    plan = load_plan(write_plan(tmp_path, [{"name": "one"}, {"name": "absent"}]))
    write_results(tmp_path / "out" / "one", trial_rows(datasets=("lego", "fern")))
    table = report(plan, tmp_path / "out").set_index("dataset")
    assert list(table["variant"]) == ["one", "one"]
    # the synthetic errors fall in the paper's order, so MSERrand is lower in each of the 3 seeds (replicates)
    assert (table["replicates"] == 3).all() and (table["MSERrand_lower_in"] == 3).all()
    assert table["p_MSERrand_below_ORB"].tolist() == pytest.approx([1 / 8, 1 / 8])  # the smallest p 3 replicates give
    assert table.loc["lego", "cells"] == 12 and -1 <= table.loc["lego", "spearman_vs_paper"] <= 1
    assert "pixel MSERrand" in table.columns
    assert pd.read_csv(tmp_path / "out" / "sensitivity.csv").shape[0] == 2
    assert "one" in (tmp_path / "out" / "report.md").read_text()


def test_a_variant_of_some_samplers_is_judged_with_the_baselines_other_cells(tmp_path):
    plan = load_plan(write_plan(tmp_path, [{"name": "baseline"}, {"name": "orb", "samplers": ["ORB"]}]))
    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "out" / "baseline", rows)
    write_results(tmp_path / "out" / "orb", [{**r, "error_pct": 1.0} for r in rows if r["sampler"] == "ORB"])
    table = report(plan, tmp_path / "out").set_index("variant")
    assert table.loc["orb", "pixel ORB"] == 1.0  # the variant's own cells ...
    assert table.loc["orb", "pixel MSERrand"] == table.loc["baseline", "pixel MSERrand"]  # ... and the baseline's
    assert table.loc["orb", "cells"] == 12 and table.loc["orb", "p_MSERrand_below_ORB"] > 0.99


@pytest.mark.slow
def test_two_variants_launch_and_report(tmp_path):
    plan = write_plan(tmp_path, [{"name": "baseline"},
                                 {"name": "mse", "datasets": ["procedural"], "trial": {"error_metric": "mse"}}])
    assert main([str(plan), "--workers", "1", "--set", "iterations=2"]) == 0
    table = pd.read_csv(tmp_path / "out" / "sensitivity.csv")
    assert set(read_results(tmp_path / "out" / "mse").trials["iterations"]) == {2}  # --set reached every launch
    assert sorted(zip(table["variant"], table["dataset"])) == [
        ("baseline", "procedural"), ("baseline", "procedural_forward"), ("mse", "procedural")]
    assert (table["trials"] == 4).all() and (table["replicates"] == 2).all()


def test_a_variant_of_one_mode_is_judged_with_the_baselines_other_mode(tmp_path):
    plan = load_plan(write_plan(tmp_path, [{"name": "baseline"},
                                           {"name": "ssim", "modes": ["patch"], "trial": {"error_metric": "ssim"}}]))
    assert variant_grid(BASE, plan["variants"][1])["modes"] == ["patch"]
    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "out" / "baseline", rows)
    write_results(tmp_path / "out" / "ssim", [{**r, "error_pct": 1.0} for r in rows if r["mode"] == "patch"])
    table = report(plan, tmp_path / "out").set_index("variant")
    assert table.loc["ssim", "patch ORB"] == 1.0 and table.loc["ssim", "patch MSERrand"] == 1.0  # its own cells
    assert table.loc["ssim", "pixel ORB"] == pytest.approx(table.loc["baseline", "pixel ORB"], rel=1e-12)  # the baseline's pixel cells (summed in another order)
    assert table.loc["ssim", "cells"] == 12 and table.loc["ssim", "trials"] == len(rows) // 2


def test_a_variant_may_train_its_own_fields(tmp_path):
    base = {**BASE, "field": {"type": "grid", "train": {"minutes": 10, "test_views": 10}}}
    base["datasets"] = [{**base["datasets"][0], "train": {"batch_rays": 1024}}, base["datasets"][1]]
    grid = variant_grid(base, {"name": "minutes_2.5", "train": {"minutes": 2.5}})
    assert [d["train"] for d in grid["datasets"]] == [{"batch_rays": 1024, "minutes": 2.5}, {"minutes": 2.5}]
    # (a dataset's own train settings come after the grid's field.train: the variant's come after both)
    keys = []
    for name, raw in (("base", base), ("variant", grid)):
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(raw))
        loaded = load_grid(tmp_path / f"{name}.yaml")
        keys.append(field_key(loaded, loaded.datasets[0]))
    assert keys[0] != keys[1]  # fields of its own


def test_a_variant_may_change_the_iteration_count():
    grid = variant_grid(BASE, {"name": "long", "iterations": 60})
    assert grid["iterations"] == 60 and BASE.get("iterations") != 60


def test_a_ladder_of_fields_reports_each_fields_psnr_and_plots_the_rank_agreement_against_it(tmp_path):
    plan = load_plan(write_plan(tmp_path, [
        {"name": "baseline", "recorded_psnr": {"lego": {"marched": 24.1, "n_pts_16": 17.4}}},
        {"name": "minutes_2.5", "train": {"minutes": 2.5}}]))
    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "out" / "baseline", rows)
    psnr = json.dumps({"marched_0.5_voxels": 23.5, "n_pts_16": 17.6, "n_pts_32": 21.1})
    write_results(tmp_path / "out" / "minutes_2.5", [{**r, "field_test_psnr": psnr, "error_pct": r["error_pct"] + 1}
                                                      for r in rows])
    table = report(plan, tmp_path / "out").set_index("variant")
    assert table.loc["baseline", ["field_psnr_marched", "field_psnr_16pts"]].tolist() == [24.1, 17.4]  # as recorded
    assert table.loc["minutes_2.5", ["field_psnr_marched", "field_psnr_16pts"]].tolist() == [23.5, 17.6]  # its trials'
    assert table.loc["minutes_2.5", "MSERrand_minus_rand"] == pytest.approx(table.loc["baseline", "MSERrand_minus_rand"])
    assert (tmp_path / "out" / "field_quality.png").stat().st_size > 10_000
    assert "field_quality.png" in (tmp_path / "out" / "report.md").read_text()


def test_the_trials_of_one_variant_and_dataset_in_two_fields_are_refused(tmp_path):
    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "out" / "v", [{**r, "field_test_psnr": json.dumps({"n_pts_16": 17.0 + i % 2})}
                                           for i, r in enumerate(rows)])
    plan = load_plan(write_plan(tmp_path, [{"name": "v"}]))
    with pytest.raises(ValueError, match="ran in 2 fields"):
        report(plan, tmp_path / "out")
