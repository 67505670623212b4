"""The committed reproduction (REPRODUCTION.md): rerunning the aggregate on the committed results
reproduces the committed report's tables and text (the lines that name when and with which commit
it was generated aside; figures are images, compared by name only)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from orchestrator.aggregate import main as aggregate
from orchestrator.grid import expand, load_grid
from orchestrator.storage import ResultStore

REPO = Path(__file__).resolve().parents[1]
RESULTS, REPORT = REPO / "reproduction" / "results", REPO / "reproduction" / "report"
# every committed results location with its committed report: the three-seed grid, the replicates,
# the tracking study
COMMITTED = [(RESULTS, REPORT),
             (REPO / "reproduction" / "replicates" / "results", REPO / "reproduction" / "replicates" / "report"),
             *[(REPO / "reproduction" / name / "results", REPO / "reproduction" / name / "report")
               for name in ("tracking", "tracking_procedural")]]
VOLATILE = ("- generated:", "- git commit")


def text_lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if not line.startswith(VOLATILE)]


@pytest.mark.slow
@pytest.mark.parametrize(("results", "report"), COMMITTED,
                         ids=["three_seeds", "replicates", "tracking", "tracking_procedural"])
def test_the_aggregate_of_the_committed_results_is_the_committed_report(tmp_path, monkeypatch, results, report):
    assert (results / "trials").is_dir() and (report / "report.md").is_file()
    monkeypatch.chdir(REPO)  # the report names its results location as given: the same relative path
    aggregate([str(results.relative_to(REPO)), "--out", str(tmp_path)])
    committed = sorted(p.relative_to(report) for p in report.rglob("*") if p.is_file())
    assert committed == sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    for relative in committed:
        if relative.suffix in (".md", ".csv", ".tex"):
            assert text_lines(tmp_path / relative) == text_lines(report / relative), relative


def test_the_committed_replicates_cover_every_view_of_each_scene_before_repeating_one():
    trials = ResultStore(str(COMMITTED[1][0])).trials()
    for dataset, group in trials.groupby("dataset"):
        views = group.drop_duplicates("replicate").sort_values("replicate")["query_view"].tolist()
        n_views = max(views) + 1
        assert len(views) >= 20, dataset
        for start in range(0, len(views) - n_views + 1, n_views):
            assert sorted(views[start:start + n_views]) == list(range(n_views)), dataset


@pytest.mark.parametrize("plan, folder", [("sensitivity", "sensitivity"), ("start_sensitivity", "start_sensitivity"),
                                          ("ssim", "ssim"), ("field_ladder", "field_ladder/table2"),
                                          ("field_ladder", "field_ladder/reduced"), ("ssim_reduced", "ssim_reduced")])
def test_the_committed_sensitivity_report_is_made_from_the_committed_variants(tmp_path, plan, folder):
    import shutil

    from orchestrator.sensitivity import load_plan, report

    committed = REPO / "reproduction" / folder
    shutil.copytree(committed, tmp_path / folder)
    report(load_plan(REPO / "experiments" / f"{plan}.yaml"), tmp_path / folder)
    for name in ("report.md", "sensitivity.csv"):
        assert (tmp_path / folder / name).read_text() == (committed / name).read_text(), name


def test_the_committed_trials_are_still_trials_of_their_grids():
    """Trial ids and field keys hash a grid's settings as it states them: every committed trial is
    one of its launched grid's, with the same settings and field (a relaunch would not rerun it)."""
    grids = sorted((REPO / "reproduction").rglob("grid.yaml"))
    assert len(grids) >= 15
    for path in grids:
        grid = load_grid(path)
        planned = {t.trial_id: t for t in expand(grid)}
        rows = ResultStore(str(path.parent)).trials()
        assert len(rows) and set(rows["trial_id"]) <= set(planned), path
        for trial_id, field, params in zip(rows["trial_id"], rows["field"], rows["params_json"]):
            assert field == f"{grid.field.type}:{planned[trial_id].field_key}", path
            assert json.loads(params) == planned[trial_id].params, path
