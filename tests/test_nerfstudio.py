"""nerfstudio data: the procedural scene written as transforms.json and read back, and bad files named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from nerfloc_core.datasets import DatasetError, load_dataset
from nerfloc_core.datasets.nerfstudio import load_nerfstudio, write_nerfstudio
from nerfloc_core.datasets.procedural import load_procedural


@pytest.fixture(scope="module")
def scene():
    """The procedural scene, small: 12 train and 3 test views at 40x40."""
    torch.set_num_threads(1)
    return load_procedural(resolution=40, n_train=12, n_test=3)


@pytest.mark.parametrize("per_frame", [False, True])
def test_the_procedural_scene_reads_back_from_nerfstudio_format(scene, tmp_path, per_frame):
    folder = write_nerfstudio(scene, tmp_path / "procedural", per_frame_intrinsics=per_frame)
    meta = json.loads((folder / "transforms.json").read_text())
    assert ("fl_x" in meta) != per_frame and ("fl_x" in meta["frames"][0]) == per_frame
    loaded = load_nerfstudio(folder)
    assert loaded.kind == "object" and loaded.camera == scene.camera
    for split in ("train", "test"):
        np.testing.assert_allclose(loaded.poses[split], scene.poses[split], atol=1e-6)
        assert (loaded.images[split] - scene.images[split]).abs().max() <= 0.5 / 255 + 1e-6  # 8-bit PNGs
    assert loaded.names["test"] == [f"test_{name}" for name in scene.names["test"]]


def test_without_split_lists_every_eighth_frame_is_a_test_view(scene, tmp_path):
    folder = write_nerfstudio(scene, tmp_path / "procedural")
    meta = json.loads((folder / "transforms.json").read_text())
    del meta["train_filenames"], meta["test_filenames"]
    (folder / "transforms.json").write_text(json.dumps(meta))
    loaded = load_nerfstudio(folder)
    paths = sorted(frame["file_path"] for frame in meta["frames"])
    assert loaded.names["test"] == [Path(p).stem for p in paths[::8]] and len(loaded.poses["train"]) == 15 - 2


def test_the_format_loads_by_name_from_the_data_root_and_from_a_grid(scene, tmp_path):
    write_nerfstudio(scene, tmp_path / "nerfstudio" / "mine")
    assert load_dataset("mine", "nerfstudio", tmp_path).camera == scene.camera
    from orchestrator.grid import load_grid
    from orchestrator.runner import load_dataset_spec

    grid = {"name": "ns", "datasets": [{"name": "mine", "format": "nerfstudio", "options": {"test_every": 4}}],
            "samplers": ["Cannyrand"], "modes": ["pixel"], "n_poses": [5], "n_pixels": [50], "n_pts": [8],
            "seeds": [0]}
    (tmp_path / "grid.yaml").write_text(yaml.safe_dump(grid))
    spec = load_grid(tmp_path / "grid.yaml").datasets[0]
    assert spec.folder == "nerfstudio/mine"
    assert len(load_dataset_spec(spec, str(tmp_path)).poses["test"]) == 3  # the file's own lists win


def rewrite(folder: Path, change) -> None:
    meta = json.loads((folder / "transforms.json").read_text())
    change(meta)
    (folder / "transforms.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(("change", "fault"), [
    (lambda m: m.pop("fl_x"), "frame 0 .*intrinsic 'fl_x' is missing"),
    (lambda m: m.update(fl_y=m["fl_x"] * 1.2), "fl_x .* and fl_y .* differ"),
    (lambda m: m.update(cx=5.0), "cx 5.0 is not the image centre"),
    (lambda m: m.update(k1=0.1), "lens distortion \\(k1\\)"),
    (lambda m: m["frames"][2].update(transform_matrix=[[1, 0], [0, 1]]), "frame 2 .*transform_matrix is not 4x4"),
    (lambda m: m["frames"][1].pop("file_path"), "frame 1 .*: a frame needs a 'file_path'"),
    (lambda m: m.update(frames=[]), "needs a non-empty 'frames' list"),
    (lambda m: m.update(w=80, cx=40.0), "image is 40x40, the intrinsics say 80x40"),
    (lambda m: m.update(test_filenames=[]), "no test frames"),
])
def test_malformed_transforms_are_named(scene, tmp_path, change, fault):
    folder = write_nerfstudio(scene, tmp_path / "procedural")
    rewrite(folder, change)
    with pytest.raises(DatasetError, match=fault):
        load_nerfstudio(folder)


def test_missing_and_corrupt_files_are_named(scene, tmp_path):
    with pytest.raises(DatasetError, match="transforms file not found: .*transforms.json"):
        load_nerfstudio(tmp_path)
    folder = write_nerfstudio(scene, tmp_path / "procedural")
    (folder / "images" / "test_r_1.png").unlink()
    with pytest.raises(DatasetError, match="image file not found: .*test_r_1.png"):
        load_nerfstudio(folder)
    (folder / "transforms.json").write_text("{not json")
    with pytest.raises(DatasetError, match="corrupt transforms file"):
        load_nerfstudio(folder)


def test_the_procedural_command_writes_nerfstudio_format(tmp_path):
    from nerfloc_core.datasets.procedural import main

    main(["--out", str(tmp_path / "ns"), "--format", "nerfstudio", "--resolution", "16", "--n-train", "9",
          "--n-test", "2"])
    loaded = load_nerfstudio(tmp_path / "ns")
    assert len(loaded.poses["train"]) == 9 and loaded.images["test"].shape == (2, 16, 16, 3)
