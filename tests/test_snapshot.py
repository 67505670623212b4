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


def test_a_snapshot_of_several_locations_holds_them_all_with_the_given_grid(tmp_path):
    from pathlib import Path

    rows = trial_rows(datasets=("lego", "fern"))
    lego, fern = [r for r in rows if r["dataset"] == "lego"], [r for r in rows if r["dataset"] == "fern"]
    write_results(tmp_path / "a", lego, grid_yaml="name: a\n")
    write_results(tmp_path / "b", fern)
    grid = Path(__file__).resolve().parents[1] / "experiments" / "quickstart.yaml"
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), str(tmp_path / "snap"), "--grid", str(grid)]) == 0
    assert len(ResultStore(tmp_path / "snap").trials()) == len(rows)
    assert "name: quickstart" in (tmp_path / "snap" / "grid.yaml").read_text()
    assert main([str(tmp_path / "a"), str(tmp_path / "snap2"), "--grid", str(tmp_path / "none.yaml")]) == 2
