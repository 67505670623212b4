"""orchestrator.aggregate on synthetic results with known values: every table against an
independent computation from the rows written, partial results, failed trials."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from scipy import stats
from synthetic_results import failed_row, trial_rows, write_results

from nerfloc_core import likelihood_study
from orchestrator.aggregate import build_report, main
from orchestrator.grid import expand, load_grid
from orchestrator.report.compare import REFERENCE
from orchestrator.report.results import read_results
from orchestrator.report.replicate_statistics import against_best, holm, sampler_pairs

KEYS = ["mode", "sampler", "dataset"]
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """(rows that count, results location): a grid plus rows that must not count."""
    rows = trial_rows()
    stale = {**rows[0], "error_pct": 1000.0, "finished_at": rows[0]["finished_at"] - pd.Timedelta(hours=1),
             "attempt_id": "stale"}  # an earlier ok attempt of the same trial: the last ok one wins
    later_failure = failed_row(rows[1], "retried and failed", 1)  # a later failed attempt of an ok trial
    only_failed = failed_row({**rows[2], "trial_id": "never-ok", "attempt_id": "x"}, "CUDA out of memory", 2)
    location = tmp_path_factory.mktemp("results")
    write_results(location, [stale] + rows, [later_failure, only_failed])
    return pd.DataFrame(rows), location


@pytest.fixture(scope="module")
def report(synthetic):
    return build_report(read_results(synthetic[1]))


def table(report, name):
    return next(t for t in report.tables if t.name == name)


def test_reader_keeps_last_ok_attempt_and_reports_failed(synthetic):
    rows, location = synthetic
    results = read_results(location)
    assert len(results.trials) == len(rows)
    assert set(results.trials["trial_id"]) == set(rows["trial_id"])
    first = results.trials.set_index("trial_id").loc[rows["trial_id"][0]]
    assert first["error_pct"] == pytest.approx(rows["error_pct"][0])  # not the stale 1000
    assert results.failed["trial_id"].tolist() == ["never-ok"]
    assert len(results.iterations) == 5 * len(rows)


def test_mean_error_interval_is_over_replicates_and_the_t_interval_only_for_the_paper(synthetic, report):
    rows, _ = synthetic
    data = table(report, "mean_error").data.astype({k: str for k in KEYS}).set_index(KEYS)
    assert len(data) == rows.groupby(KEYS).ngroups
    for key, group in rows.groupby(KEYS):
        errors = group["error_pct"].to_numpy()
        seed_means = group.groupby("seed")["error_pct"].mean()  # every seed is one start on one view
        assert data.loc[key, "mean_error_pct"] == pytest.approx(errors.mean())
        assert data.loc[key, "n_replicates"] == 3 and data.loc[key, "n_trials"] == len(errors)
        low, high = data.loc[key, ["ci95_low_pct", "ci95_high_pct"]]
        assert seed_means.min() - 1e-9 <= low < errors.mean() < high <= seed_means.max() + 1e-9  # within the replicates' means
        half = stats.t.ppf(0.975, len(errors) - 1) * stats.sem(errors)
        assert data.loc[key, "paper_t_ci95_halfwidth_pct"] == pytest.approx(half)
    shown = table(report, "mean_error").display
    key = ("pixel", "MSER", "lego")
    assert shown.loc[key[:2], key[2]] == (f"{data.loc[key, 'mean_error_pct']:.2f} [{data.loc[key, 'ci95_low_pct']:.2f}, "
                                          f"{data.loc[key, 'ci95_high_pct']:.2f}] n=3")
    compared = table(report, "compare_mean_error")
    assert compared.display.loc[key[:2], (key[2], "ours")] == \
        f"{data.loc[key, 'mean_error_pct']:.2f} ± {data.loc[key, 'paper_t_ci95_halfwidth_pct']:.2f}"
    assert "the paper's 95% confidence half-width" in compared.caption


def test_best_cell_per_dataset_and_mode_is_marked(synthetic, report):
    rows, _ = synthetic
    bold = table(report, "mean_error").bold
    means = rows.groupby(KEYS)["error_pct"].mean()
    for (mode, dataset), group in means.groupby(level=["mode", "dataset"]):
        best = group.idxmin()[1]
        marked = bold.loc[mode, dataset]
        assert marked[marked].index.tolist() == [best]
    assert "\\bfseries" in table(report, "mean_error").to_latex()


def test_te_re_at_chosen_setting(synthetic, report):
    rows, _ = synthetic
    chosen = rows[(rows["n_pixels"] == 100) & (rows["n_poses"] == 45)]
    data = table(report, "te_re").data.astype({k: str for k in KEYS}).set_index(KEYS)
    expected = chosen.groupby(KEYS)[["translation_error_pct", "rotation_error_pct"]].mean()
    pd.testing.assert_frame_equal(data[expected.columns].sort_index(), expected.sort_index(), check_names=False)
    assert (data["n_trials"] == 2 * 3).all()  # n_pts x seeds


def test_forward_passes_are_exact_minima(synthetic, report):
    rows, _ = synthetic
    t = table(report, "forward_passes")
    data = t.data.astype({k: str for k in KEYS}).set_index(KEYS)
    for key, group in rows.groupby(KEYS):
        reached = [int(v) for v in group["forward_passes_to_10pct"] if pd.notna(v)]
        if reached:
            assert data.loc[key, "forward_passes"] == min(reached)
            fastest = group.loc[group["forward_passes_to_10pct"].idxmin()]
            assert data.loc[key, ["n_poses", "n_pixels", "n_pts"]].tolist() == fastest[["n_poses", "n_pixels", "n_pts"]].tolist()
        else:
            assert pd.isna(data.loc[key, "forward_passes"])
            assert t.display.loc[key[:2], key[2]] == "–"
    assert (t.display.loc[("pixel", "ORB")] == "–").all()  # ORB errors are never below 25%


def test_comparison_with_paper_and_missing_datasets(synthetic, report):
    rows, _ = synthetic
    paper = pd.read_csv(REFERENCE / "paper_table_mean_error.csv").set_index(KEYS)["mean_error_pct"]
    compared = table(report, "compare_mean_error")
    data = compared.data.astype({k: str for k in KEYS}).set_index(KEYS)
    assert len(data) == 2 * 12  # the paper's cells of the datasets both have: lego and drums
    ours = rows.groupby(KEYS)["error_pct"].mean()
    key = ("patch", "MSERrand", "drums")
    assert data.loc[key, "difference"] == pytest.approx(ours[key] - paper[key])
    assert list(dict.fromkeys(compared.display.columns.get_level_values(0))) == ["lego", "drums"]  # not chair, procedural
    assert any("No results for the paper's datasets: chair, fern, flower" in note for note in report.notes)

    agreement = table(report, "rank_agreement").data.set_index(["quantity", "dataset"])
    lego = ours.xs("lego", level="dataset")
    paper_lego = paper.xs("lego", level="dataset").loc[lego.index]
    rho = stats.spearmanr(lego.to_numpy(), paper_lego.to_numpy()).statistic
    assert agreement.loc[("Mean error (%)", "lego"), "spearman_rho"] == pytest.approx(rho)
    assert set(agreement.index.get_level_values("dataset")) == {"lego", "drums"}
    over_replicates = table(report, "rank_agreement_replicates").data.set_index("dataset")
    assert over_replicates.loc["lego", "spearman_rho"] == pytest.approx(rho)  # the same cells, balanced
    assert over_replicates.loc["lego", "n_replicates"] == 3
    assert over_replicates.loc["lego", "ci95_low"] <= rho <= over_replicates.loc["lego", "ci95_high"]


def test_a_scene_the_paper_does_not_have_gets_no_comparison_tables_and_one_note(tmp_path):
    write_results(tmp_path, trial_rows(datasets=("procedural",), samplers=["ORB", "rand"]))
    report = build_report(read_results(tmp_path))
    assert not [t for t in report.tables if t.name.startswith(("compare_", "rank_agreement"))]
    assert sum("no comparison with the paper" in note for note in report.notes) == 1


def test_holm_matches_hand_computation():
    p = np.array([0.01, 0.04, 0.03, 0.20])
    # sorted 0.01, 0.03, 0.04, 0.20 times 4, 3, 2, 1 -> 0.04, 0.09, 0.08 -> monotone 0.09, 0.20
    np.testing.assert_allclose(holm(p), [0.04, 0.09, 0.09, 0.20])
    assert holm(np.array([0.5, 0.6])).tolist() == [1.0, 1.0]


def test_wilcoxon_over_replicates(synthetic):
    rows, location = synthetic
    pairs = sampler_pairs(read_results(location).trials).set_index(["dataset", "sampler_a", "sampler_b"])
    assert len(pairs) == 3 * 15  # per dataset, every pair
    lego = rows[rows["dataset"] == "lego"]
    cell = ["mode", "n_poses", "n_pixels", "n_pts", "seed"]
    a = lego[lego["sampler"] == "ORB"].set_index(cell)["error_pct"]
    b = lego[lego["sampler"] == "MSERrand"].set_index(cell)["error_pct"].loc[a.index]
    per_seed = (a - b).groupby(level="seed").mean().to_numpy()  # one difference per replicate
    result = pairs.loc[("lego", "ORB", "MSERrand")]
    assert result["n_replicates"] == 3 and result["a_lower"] == 0
    assert result["mean_difference_pct"] == pytest.approx(per_seed.mean())
    assert result["p_wilcoxon"] == pytest.approx(stats.wilcoxon(per_seed).pvalue)
    lego_pairs = pairs.loc["lego"]
    assert result["p_holm"] == pytest.approx(holm(lego_pairs["p_wilcoxon"].to_numpy())[
        lego_pairs.index.get_loc(("ORB", "MSERrand"))])


@pytest.mark.slow
def test_partial_results_aggregate_and_say_what_is_missing(tmp_path):
    rows = trial_rows(datasets=("drums", "fern"), samplers=["ORB", "MSER"], modes=("pixel",))
    rows = [r for r in rows if not (r["dataset"] == "fern" and r["sampler"] == "ORB")]
    rows = [r for r in rows if r["n_poses"] == 5]  # no trial at the TE/RE setting (100, 45)
    failures = [failed_row({**rows[0], "trial_id": f"bad{n}"}, "worker died", n) for n in range(3)]
    write_results(tmp_path / "results", rows, failures)
    study = [{"sampler": s, "axis": a, "angle_deg": float(angle), "error": abs(angle) / w,
              "likelihood": np.exp(-abs(angle) / w / 2), "n_pixels": 1000}
             for s, w in [("ORB", 0.5), ("MSER", 2)] for a in ("x", "y") for angle in range(-30, 31, 5)]  # fmt: skip
    (tmp_path / "results" / "likelihood").mkdir()
    likelihood_study.write_csv(study, tmp_path / "results" / "likelihood" / "lego.csv")  # the study's own writer
    main([str(tmp_path / "results"), "--out", str(tmp_path / "out")])

    out = tmp_path / "out"
    for name in ("te_re", "compare_te", "compare_re"):
        assert not (out / "tables" / f"{name}.csv").exists()  # no trials at its setting: the notes say so
    for name in ["mean_error", "forward_passes", "compare_mean_error", "compare_forward_passes", "rank_agreement",
                 "sampler_pairs_replicates", "per_replicate", "failed_trials"]:  # fmt: skip
        for suffix in ("md", "tex", "csv"):
            assert (out / "tables" / f"{name}.{suffix}").stat().st_size > 0
    for name in ["heatmap_16pt", "heatmap_64pt", "convergence", "likelihood"]:
        assert (out / "figures" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert b"<svg" in (out / "figures" / f"{name}.svg").read_bytes()[:1000]

    for tex in (out / "tables").glob("*.tex"):
        body = re.sub(r"\\label\{[^}]*\}", "", tex.read_text().split("\n", 1)[1])  # after "% needs ..."
        assert all(rule in body for rule in ("\\toprule", "\\midrule", "\\bottomrule")), tex.name
        assert re.search(r"(?<!\\)[%_#±≤−°]", body) is None, f"unescaped LaTeX in {tex.name}"

    report = (out / "report.md").read_text()
    assert "No results for the paper's datasets: lego, chair, flower." in report
    assert "No results for the paper's samplers: ORBrand, randfix, rand, MSERrand." in report
    assert "No results for the paper's modes: patch." in report
    assert "No trials with N_pixels = 100 and N_poses = 45" in report
    assert "Failed trials, not counted: 3" in report
    assert "No likelihood-study results" not in report
    mean = pd.read_csv(out / "tables" / "mean_error.csv")
    assert mean["n_trials"].sum() == len(rows)  # failed attempts never count
    assert 99.0 not in set(mean["mean_error_pct"])
    shown = pd.read_csv(out / "tables" / "compare_mean_error.csv")
    assert set(shown.loc[shown["n_trials"] > 0, "dataset"]) == {"drums", "fern"}


def test_no_finished_trials_yet(tmp_path):
    write_results(tmp_path / "results", [])  # a grid that has just started
    main([str(tmp_path / "results"), "--out", str(tmp_path / "empty")])
    assert "No trial has finished yet" in (tmp_path / "empty" / "report.md").read_text()
    assert (tmp_path / "empty" / "index.html").is_file()

    row = trial_rows(datasets=("lego",), samplers=["rand"], modes=("pixel",))[0]
    write_results(tmp_path / "results", [], [failed_row(row, "boom", 0)])
    main([str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    report = (tmp_path / "out" / "report.md").read_text()
    assert "No trial has finished yet" in report
    assert "Failed trials" in report


def test_datasets_and_samplers_in_paper_order_then_others(report):
    shown = table(report, "mean_error").display
    assert list(shown.columns) == ["lego", "drums", "procedural"]
    samplers = ["ORB", "ORBrand", "randfix", "rand", "MSER", "MSERrand"]
    assert list(shown.index) == list(itertools.product(["patch", "pixel"], samplers))


def test_progress_against_the_launched_grid(tmp_path):
    grid_yaml = (REPO / "experiments" / "quickstart.yaml").read_text()
    planned = [t.trial_id for t in expand(load_grid(REPO / "experiments" / "quickstart.yaml"))]
    rows = [{**row, "trial_id": trial_id} for row, trial_id in zip(trial_rows(datasets=("procedural",)), planned[:10])]
    failures = [failed_row({**rows[0], "trial_id": trial_id}, "boom", n) for n, trial_id in enumerate(planned[10:12])]
    write_results(tmp_path, rows, failures, grid_yaml)
    report = build_report(read_results(tmp_path))
    progress = table(report, "progress").data.set_index("dataset")
    assert progress.loc["procedural"].to_dict() == {"done": 10, "failed": 2, "to run": len(planned) - 12, "all": len(planned)}
    assert report.metadata["trials done"] == f"10 of {len(planned)}"


SHAPES = {
    "one sampler": dict(datasets=("lego",), samplers=["rand"]),
    "one sampler, one mode, one dataset": dict(datasets=("fern",), samplers=["MSER"], modes=("patch",)),
    "two samplers, a dataset outside the paper": dict(datasets=("procedural",), samplers=["ORB", "rand"]),
}


@pytest.mark.slow
@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_any_grid_shape_aggregates(tmp_path, shape):
    rows = trial_rows(**SHAPES[shape])
    write_results(tmp_path / "results", rows)
    main([str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    assert (tmp_path / "out" / "index.html").is_file()
    mean = pd.read_csv(tmp_path / "out" / "tables" / "mean_error.csv")
    assert mean["n_trials"].sum() == len(rows)
    assert (tmp_path / "out" / "tables" / "sampler_pairs_replicates.csv").exists() == (len(SHAPES[shape]["samplers"]) > 1)


@pytest.mark.slow
def test_a_failed_aggregate_leaves_the_previous_report_whole(tmp_path, monkeypatch):
    import orchestrator.aggregate as aggregate

    write_results(tmp_path / "results", trial_rows(datasets=("lego",), samplers=["rand", "MSER"]))
    out = tmp_path / "out"
    main([str(tmp_path / "results"), "--out", str(out)])
    (out / "notes.txt").write_text("mine")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def broken(report):
        raise OSError("disk full")

    monkeypatch.setattr(aggregate, "render_page", broken)  # the last file written
    with pytest.raises(SystemExit, match=f"error: cannot write the report to {out}: disk full"):
        main([str(tmp_path / "results"), "--out", str(out)])
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "results"]  # nothing left beside it

    monkeypatch.undo()
    write_results(tmp_path / "other", trial_rows(datasets=("lego",), samplers=["rand"]))
    main([str(tmp_path / "other"), "--out", str(out)])  # a new report replaces the old one whole
    assert not (out / "tables" / "sampler_pairs_replicates.csv").exists() and (out / "notes.txt").read_text() == "mine"


def test_an_unreadable_part_is_skipped_and_named(tmp_path):
    rows = trial_rows(datasets=("lego",), samplers=["rand", "MSER"])
    write_results(tmp_path / "results", rows)  # two parts
    first = sorted((tmp_path / "results" / "trials").glob("*.parquet"))[0]
    first.write_bytes(first.read_bytes()[:100])
    (tmp_path / "results" / "trials" / "notes.txt").write_text("a stray file")
    main([str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    report = (tmp_path / "out" / "report.md").read_text()
    assert f"Unreadable part file skipped (the next launch sets it aside in quarantine/ and reruns its trials): {first}" \
        in report
    n_left = len(read_results(tmp_path / "results").trials)
    assert 0 < n_left < len(rows) and pd.read_csv(tmp_path / "out" / "tables" / "mean_error.csv")["n_trials"].sum() == n_left


def test_mserrand_against_each_sampler_per_dataset_and_mode_over_replicates():
    rows = trial_rows(datasets=("lego", "fern"))
    data = against_best(pd.DataFrame(rows)).set_index(["dataset", "mode", "against"])
    assert set(data.index.get_level_values(0)) == {"lego", "fern"}
    assert set(data.index.get_level_values(1)) == {"pixel", "patch", "both"}
    orb = data.loc[("lego", "both", "ORB")]
    assert orb["n_replicates"] == 3 and orb["a_lower"] == 3  # the seeds, not the 48 cells
    assert orb["p_wilcoxon"] == pytest.approx(1 / 8) and orb["p_sign"] == pytest.approx(1 / 8)  # all 3 of 3 one way


def test_a_launched_grid_that_is_an_alias_bomb_is_not_expanded(tmp_path):
    grid = (REPO / "experiments" / "quickstart.yaml").read_text()
    bomb = ["  a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    bomb += [f"  a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 6)]  # 9**6 strings expanded
    write_results(tmp_path / "results", trial_rows(datasets=("lego",), samplers=["rand"]),
                  grid_yaml=grid + "trial:\n" + "\n".join(bomb) + "\n")
    report = build_report(read_results(tmp_path / "results"))
    assert report.metadata["grid"] == "no readable grid.yaml in the results"
    assert not [t for t in report.tables if t.name == "progress"]


def test_samplers_beyond_the_paper_follow_its_six_in_registry_order(tmp_path):
    write_results(tmp_path, trial_rows(datasets=("lego",), samplers=["Cannyrand", "GFTT", "MSERrand", "rand"],
                                       modes=("pixel",)))
    shown = table(build_report(read_results(tmp_path)), "mean_error").display
    assert [sampler for _, sampler in shown.index] == ["rand", "MSERrand", "GFTT", "Cannyrand"]


def test_several_resamplers_are_shown_apart_and_rows_without_one_count_as_the_papers(tmp_path):
    old = trial_rows(datasets=("lego",), samplers=["MSERrand", "Cannyrand"], modes=("pixel",))  # no resampler
    mcl = [{**row, "trial_id": f"m{row['trial_id']}", "attempt_id": f"m{row['attempt_id']}", "resampler": "mcl",
            "error_pct": 1.0} for row in old if row["sampler"] == "MSERrand"]
    write_results(tmp_path, old)
    for part in (tmp_path / "trials").glob("part-*.parquet"):  # as written before the column existed
        pq.write_table(pq.read_table(part).drop_columns("resampler"), part)
    write_results(tmp_path, mcl)
    results = read_results(tmp_path)
    assert results.trials["resampler"].isna().sum() == len(old) and set(results.trials["resampler"].dropna()) == {"mcl"}
    data = table(build_report(results), "mean_error").data.set_index("sampler")
    assert list(data.index) == ["MSERrand", "MSERrand / mcl", "Cannyrand"]
    assert data.loc["MSERrand / mcl", "mean_error_pct"] == 1.0
    assert data.loc["MSERrand", "n_trials"] == len(mcl)


def test_rows_with_no_sampler_dataset_or_mode_are_left_out_and_reported(tmp_path):
    rows = trial_rows(datasets=("lego",))[:20]
    damaged = [{**rows[0], "trial_id": "t-null", "attempt_id": "n1", "sampler": None},
               {**rows[1], "trial_id": "t-null2", "attempt_id": "n2", "dataset": None, "mode": None}]
    write_results(tmp_path, rows + damaged)
    results = read_results(tmp_path)
    assert len(results.trials) == len(rows)
    report = build_report(results)
    assert any("2 trial row(s) with no dataset, sampler, mode left out" in note for note in report.notes)


@pytest.mark.parametrize("grid_yaml", [b"name: caf\xe9\n", None])
def test_a_grid_yaml_that_is_not_text_or_a_folder_gives_a_report_without_the_grid(tmp_path, grid_yaml):
    write_results(tmp_path, trial_rows(datasets=("lego",))[:10])
    if grid_yaml is None:
        (tmp_path / "grid.yaml").mkdir()
    else:
        (tmp_path / "grid.yaml").write_bytes(grid_yaml)
    report = build_report(read_results(tmp_path))
    assert report.grid_text is None and any("grid.yaml of the results cannot be read" in n for n in report.notes)


def test_aggregate_of_a_missing_path_or_a_file_is_not_a_results_location(tmp_path):
    (tmp_path / "file").write_text("x")
    for location in (tmp_path / "nonexistent", tmp_path / "file", tmp_path):
        with pytest.raises(SystemExit, match="not a results location"):
            main([str(location), "--out", str(tmp_path / "report")])
    assert not (tmp_path / "report").exists()


def test_a_relaunch_with_other_settings_does_not_mix_trials_in_a_cell(tmp_path):
    grid_yaml = (REPO / "experiments" / "quickstart.yaml").read_text()
    planned = [t.trial_id for t in expand(load_grid(REPO / "experiments" / "quickstart.yaml"))]
    rows = trial_rows(datasets=("procedural",), samplers=["rand"], modes=("pixel",))[:6]
    ours = [{**row, "trial_id": trial_id} for row, trial_id in zip(rows[:3], planned)]
    earlier = [{**row, "iterations": 1, "error_pct": 99.0} for row in rows[3:]]  # an earlier grid's trials
    write_results(tmp_path, ours + earlier, grid_yaml=grid_yaml)
    report = build_report(read_results(tmp_path))
    assert report.metadata["trials done"] == f"3 of {len(planned)}"
    assert int(table(report, "mean_error").data["n_trials"].sum()) == 3
    assert any("3 trial(s) of other settings left out" in note for note in report.notes)
