"""orchestrator.sensitivity: variant grids, a real launch of two variants, the report's statistics."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import yaml

from orchestrator.grid import GridError, expand, field_key, load_grid
from orchestrator.sensitivity import load_plan, main, report, variant_grid

from synthetic_results import trial_rows, write_results

SMALL = {"splits": ["test"], "resolution": 32}
BASE = {"name": "base", "datasets": [{"name": "procedural", "format": "procedural", "options": {**SMALL, "n_test": 2}},
                                     {"name": "procedural_forward", "format": "procedural", "options": SMALL}],
        "samplers": ["ORB", "MSERrand"], "modes": ["pixel"], "n_poses": [6], "n_pixels": [40], "n_pts": [8],
        "seeds": [0, 1], "iterations": 3, "field": {"type": "exact"}, "mlflow": {"enabled": False},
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
    assert main([str(plan), "--workers", "1"]) == 0
    table = pd.read_csv(tmp_path / "out" / "sensitivity.csv")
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
    grid = variant_grid(base, {"name": "minutes_2.5", "train": {"minutes": 2.5}})
    assert grid["field"] == {"type": "grid", "train": {"minutes": 2.5, "test_views": 10}}
    keys = []
    for name, raw in (("base", base), ("variant", grid)):
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(raw))
        loaded = load_grid(tmp_path / f"{name}.yaml")
        keys.append(field_key(loaded, loaded.datasets[0]))
    assert keys[0] != keys[1]  # fields of its own


def test_a_variant_may_change_the_iteration_count():
    grid = variant_grid(BASE, {"name": "long", "iterations": 60})
    assert grid["iterations"] == 60 and BASE.get("iterations") != 60
