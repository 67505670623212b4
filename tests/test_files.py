"""nerfloc_core.files.atomic_path and orchestrator.locations.published: a file appears whole or not at all."""

from __future__ import annotations

import pyarrow.fs as pafs
import pytest

from nerfloc_core.files import atomic_path
from orchestrator.locations import open_location, published, read_file


def test_a_file_appears_only_when_its_block_ends(tmp_path):
    path = tmp_path / "sub" / "field.pt"
    with atomic_path(path) as tmp:
        tmp.write_text("new")
        assert not path.exists() and tmp.name.startswith(".field.pt.partial-")
    assert path.read_text() == "new" and [p.name for p in path.parent.iterdir()] == ["field.pt"]


def test_an_error_leaves_the_previous_file_and_no_temporary(tmp_path):
    path = tmp_path / "field.pt"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash while writing")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["field.pt"]


def test_a_folder_replaces_the_previous_folder(tmp_path):
    (tmp_path / "trials").mkdir()
    (tmp_path / "trials" / "stale.parquet").write_text("old")
    with atomic_path(tmp_path / "trials") as staging:
        staging.mkdir()
        (staging / "part.parquet").write_text("new")
    assert [p.name for p in tmp_path.iterdir()] == ["trials"]
    assert [p.name for p in (tmp_path / "trials").iterdir()] == ["part.parquet"]


@pytest.mark.parametrize("uri", [False, True])
def test_published_and_read_file_on_paths_and_uris(tmp_path, uri):
    location = f"memory://{tmp_path}/x/grid.yaml" if uri else str(tmp_path / "x" / "grid.yaml")
    fs, path = open_location(location)
    assert read_file(fs, path, missing_ok=True) is None
    with pytest.raises(OSError):
        read_file(fs, path)
    with published(fs, path) as target, fs.open_output_stream(target) as stream:
        stream.write(b"name: quick")
    assert read_file(fs, path) == b"name: quick"
    assert isinstance(fs, pafs.LocalFileSystem) != uri


def test_a_folder_is_swapped_in_one_step_where_the_system_can(tmp_path, monkeypatch):
    import os

    from nerfloc_core import files

    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "a").write_text("new")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "a").write_text("old")
    renames = []
    monkeypatch.setattr(os, "replace", lambda *a: renames.append(a))  # a two-step move would call it
    files.replace_path(tmp_path / "new", tmp_path / "old")
    assert renames == [] and (tmp_path / "old" / "a").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["old"]
