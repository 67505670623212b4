"""orchestrator.snapshot: the same rows in one file per table, read back identically."""

from __future__ import annotations

import pandas as pd

from orchestrator.snapshot import main
from orchestrator.storage import ResultStore

from synthetic_results import failed_row, trial_rows, write_results


def test_a_snapshot_holds_every_attempt_and_reads_back_the_same(tmp_path):
    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "src", rows[:50], failed=[failed_row(rows[3], "boom", 500)], grid_yaml="name: x\n")
    write_results(tmp_path / "src", rows[50:])  # a second launch's parts
    assert main([str(tmp_path / "src"), str(tmp_path / "snap")]) == 0
    assert main([str(tmp_path / "src"), str(tmp_path / "snap")]) == 0  # again: replaced, not doubled
    source, copy = ResultStore(tmp_path / "src"), ResultStore(tmp_path / "snap")
    assert copy.read("trials").num_rows == source.read("trials").num_rows == len(rows) + 1
    assert [p.name for p in (tmp_path / "snap" / "trials").iterdir()] == ["part-snapshot.parquet"]
    key = ["trial_id"]
    pd.testing.assert_frame_equal(copy.trials().sort_values(key).reset_index(drop=True),
                                  source.trials().sort_values(key).reset_index(drop=True))
    pd.testing.assert_frame_equal(copy.iterations().sort_values(key + ["iteration"]).reset_index(drop=True),
                                  source.iterations().sort_values(key + ["iteration"]).reset_index(drop=True))
    assert (tmp_path / "snap" / "grid.yaml").read_text() == "name: x\n"
    assert main([str(tmp_path / "src"), str(tmp_path / "src")]) == 2


def test_a_snapshot_of_several_locations_holds_them_all(tmp_path):
    rows = trial_rows(datasets=("lego", "fern"))
    lego, fern = [r for r in rows if r["dataset"] == "lego"], [r for r in rows if r["dataset"] == "fern"]
    write_results(tmp_path / "a", lego, grid_yaml="name: a\n")
    write_results(tmp_path / "b", fern)
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), str(tmp_path / "snap")]) == 0
    assert len(ResultStore(tmp_path / "snap").trials()) == len(rows)
    assert (tmp_path / "snap" / "grid.yaml").read_text() == "name: a\n"
    assert main([str(tmp_path / "a"), str(tmp_path / "snap2"), "--grid", str(tmp_path / "none.yaml")]) == 2


def test_locations_holding_the_same_attempts_give_each_attempt_once(tmp_path):
    import shutil

    rows = trial_rows(datasets=("lego", "fern"))
    lego, fern = [r for r in rows if r["dataset"] == "lego"], [r for r in rows if r["dataset"] == "fern"]
    write_results(tmp_path / "a", lego + fern[:10], grid_yaml="name: a\n")
    shutil.copytree(tmp_path / "a", tmp_path / "b")  # a location copied from another, then grown
    write_results(tmp_path / "b", fern[10:])
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), str(tmp_path / "snap")]) == 0
    copy = ResultStore(tmp_path / "snap")
    assert copy.read("trials").num_rows == len(rows)  # every attempt once, not the copied ones twice
    assert copy.read("iterations").num_rows == ResultStore(tmp_path / "b").read("iterations").num_rows
    assert sorted(copy.trials()["trial_id"]) == sorted(r["trial_id"] for r in rows)


def test_a_snapshot_of_a_grid_holds_only_that_grids_trials(tmp_path):
    from pathlib import Path

    from orchestrator.grid import expand, load_grid

    grid = Path(__file__).resolve().parents[1] / "experiments" / "quickstart.yaml"
    specs = expand(load_grid(grid))
    rows = trial_rows(datasets=("procedural",))
    rows = [{**r, "trial_id": spec.trial_id} for r, spec in zip(rows, specs)] + rows[len(specs):]
    write_results(tmp_path / "src", rows)
    assert main([str(tmp_path / "src"), str(tmp_path / "all")]) == 0
    assert main([str(tmp_path / "src"), str(tmp_path / "grid"), "--grid", str(grid)]) == 0
    assert main([str(tmp_path / "src"), str(tmp_path / "fewer"), "--grid", str(grid), "--set", "seeds=[0]"]) == 0
    assert len(ResultStore(tmp_path / "all").trials()) == len(rows) > len(specs)
    assert set(ResultStore(tmp_path / "grid").trials()["trial_id"]) == {s.trial_id for s in specs}
    assert len(ResultStore(tmp_path / "fewer").trials()) == len(specs) // 2
    # no complete cell: an empty snapshot, not a traceback
    write_results(tmp_path / "one", rows[:1])
    assert main([str(tmp_path / "one"), str(tmp_path / "none"), "--grid", str(grid), "--complete-cells"]) == 0
    assert len(ResultStore(tmp_path / "none").trials()) == 0


def test_complete_cells_keeps_the_cells_where_every_sampler_and_mode_finished():
    from orchestrator.grid import Grid, expand
    from orchestrator.snapshot import complete_cells

    grid = Grid.model_validate({"name": "g", "datasets": [{"name": "procedural", "format": "procedural"}],
                                "samplers": ["rand", "ORB"], "modes": ["pixel", "patch"], "n_poses": [5, 10],
                                "n_pixels": [100], "n_pts": [16], "seeds": [0, 1], "field": {"type": "procedural"}})
    trials = expand(grid)
    missing = next(t for t in trials if t.params["sampler"] == "ORB" and t.params["n_poses"] == 10
                   and t.params["seed"] == 1)
    kept = complete_cells(trials, {t.trial_id for t in trials} - {missing.trial_id})
    assert len(kept) == len(trials) - 4  # one of the four cells loses all four of its (sampler, mode) trials
    assert all((t.params["n_poses"], t.params["seed"]) != (10, 1) for t in kept)
    assert complete_cells(trials, set()) == []


def test_a_snapshot_refuses_a_results_location_at_its_target(tmp_path):
    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "src", rows[:3])
    write_results(tmp_path / "victim", rows)  # a launch's location: many part files
    assert main([str(tmp_path / "src"), str(tmp_path / "victim")]) == 2
    assert len(ResultStore(tmp_path / "victim").trials()) == len(rows)  # untouched
    (tmp_path / "locked").mkdir()
    (tmp_path / "locked" / "LOCK").write_text("")
    assert main([str(tmp_path / "src"), str(tmp_path / "locked")]) == 2  # a launch location, even unlocked


def test_a_snapshot_refuses_a_target_a_launch_holds(tmp_path, capsys):
    from orchestrator.storage import ResultStore as Store

    write_results(tmp_path / "src", trial_rows(datasets=("lego",))[:3])
    with Store(tmp_path / "held").lock("L-running"):
        assert main([str(tmp_path / "src"), str(tmp_path / "held")]) == 4
    assert "L-running" in capsys.readouterr().err


def test_a_snapshot_is_swapped_in_whole_and_keeps_the_targets_other_entries(tmp_path, monkeypatch):
    import pytest

    from orchestrator import snapshot as snap

    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "old", rows[:5], grid_yaml="name: old\n")
    write_results(tmp_path / "new", rows[5:20], grid_yaml="name: new\n")
    assert main([str(tmp_path / "old"), str(tmp_path / "snap")]) == 0
    (tmp_path / "snap" / "likelihood").mkdir()
    (tmp_path / "snap" / "likelihood" / "lego.csv").write_text("a\n1\n")
    real = snap.write_tables

    def crash_after_the_first_table(stores, folder, trial_ids):
        real(stores, folder, trial_ids)
        raise KeyboardInterrupt  # killed between the tables

    monkeypatch.setattr(snap, "write_tables", crash_after_the_first_table)
    with pytest.raises(KeyboardInterrupt):
        main([str(tmp_path / "new"), str(tmp_path / "snap")])
    copy = ResultStore(tmp_path / "snap")
    assert len(copy.trials()) == 5 and set(copy.iterations()["trial_id"]) == set(copy.trials()["trial_id"])
    monkeypatch.setattr(snap, "write_tables", real)
    assert main([str(tmp_path / "new"), str(tmp_path / "snap")]) == 0
    assert len(copy.trials()) == 15 and (tmp_path / "snap" / "grid.yaml").read_text() == "name: new\n"
    assert (tmp_path / "snap" / "likelihood" / "lego.csv").read_text() == "a\n1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new", "old", "snap"]  # no staging left


def test_a_snapshot_names_the_unreadable_parts_it_left_out_and_so_does_its_report(tmp_path, capsys):
    import json

    from orchestrator.aggregate import build_report
    from orchestrator.report.results import read_results

    rows = trial_rows(datasets=("lego",))
    write_results(tmp_path / "src", rows[:5])
    write_results(tmp_path / "src", rows[5:10])
    part = sorted((tmp_path / "src" / "trials").glob("part-*.parquet"))[0]
    part.write_bytes(part.read_bytes()[:100])
    assert main([str(tmp_path / "src"), str(tmp_path / "snap")]) == 0
    assert str(part) in capsys.readouterr().err
    assert list(json.loads((tmp_path / "snap" / "snapshot.json").read_text())["unreadable"]) == [str(part)]
    notes = build_report(read_results(tmp_path / "snap")).notes
    assert any(str(part) in note for note in notes)
