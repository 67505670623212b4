"""The render CLI writes a PNG of the right size and prints the PSNR of the view it rendered."""

from __future__ import annotations

import json
import re

import cv2
import pytest
import torch

from nerfloc_core.cli import render
from nerfloc_core.datasets import load_dataset
from nerfloc_core.fields import GridField, save_field
from nerfloc_core.render.renderer import render_image


@pytest.fixture(scope="module")
def lego(data_root):
    return load_dataset("lego", "blender", data_root)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A small untrained field with random grids: its renders are not blank."""
    torch.manual_seed(0)
    field = GridField([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], [16, 16, 16], n_features=4, hidden=8, density_scale=5.0)
    with torch.no_grad():
        field.density.normal_(0.0, 2.0)
        field.features.normal_()
    path = tmp_path_factory.mktemp("field") / "field.pt"
    save_field(field, path, {"dataset": "lego"})
    return field, path


def run(argv, capsys) -> str:
    render.main([str(a) for a in argv])
    return capsys.readouterr().out


def test_renders_a_test_view_and_prints_its_psnr(lego, checkpoint, data_root, tmp_path, capsys):
    field, path = checkpoint
    out = tmp_path / "view.png"
    printed = run(["--checkpoint", path, "--data-root", data_root, "--dataset", "lego", "--view", 2,
                   "--split", "test", "--pts", 16, "--out", out], capsys)
    image = cv2.imread(str(out))
    assert image.shape == (lego.camera.height, lego.camera.width, 3)
    expected = render_image(field, lego.camera, lego.split("test")[1][2], 16).clamp(0, 1)
    assert abs(image[..., ::-1] / 255.0 - expected.numpy()).max() <= 0.5 / 255 + 1e-6
    target = lego.split("test")[0][2]
    psnr = float(-10 * torch.log10(torch.mean((expected - target) ** 2)))
    match = re.search(r"PSNR against test view 2: ([\d.]+) dB", printed)
    assert match and float(match.group(1)) == pytest.approx(psnr, abs=0.006)


def test_a_pose_given_as_numbers_or_json_renders_that_pose(lego, checkpoint, data_root, tmp_path, capsys):
    _, path = checkpoint
    pose = lego.split("test")[1][5]
    by_view, by_numbers, by_json = tmp_path / "view.png", tmp_path / "numbers.png", tmp_path / "json.png"
    common = ["--checkpoint", path, "--data-root", data_root, "--dataset", "lego", "--pts", 16]
    run(common + ["--view", 5, "--out", by_view], capsys)
    printed = run(common + ["--pose", *pose.reshape(-1).tolist(), "--out", by_numbers], capsys)
    assert "PSNR" not in printed
    pose_file = tmp_path / "pose.json"
    pose_file.write_text(json.dumps({"transform_matrix": pose.tolist()}))
    run(common + ["--pose", pose_file, "--out", by_json], capsys)
    reference = cv2.imread(str(by_view))
    assert reference.std() > 1.0  # the random field shows something
    for other in (by_numbers, by_json):
        assert (cv2.imread(str(other)) == reference).all()


def test_bad_inputs_give_clear_errors(checkpoint, data_root, tmp_path, capsys):
    _, path = checkpoint
    common = ["--data-root", data_root, "--dataset", "lego", "--out", tmp_path / "x.png"]
    with pytest.raises(SystemExit, match="out of range"):
        run(["--checkpoint", path, "--view", 99] + common, capsys)
    with pytest.raises(SystemExit, match="missing.pt"):
        run(["--checkpoint", tmp_path / "missing.pt", "--view", 0] + common, capsys)
    with pytest.raises(SystemExit, match="16 numbers"):
        run(["--checkpoint", path, "--pose", 1, 2, 3] + common, capsys)


def test_a_garbage_or_nan_checkpoint_is_refused_naming_it(checkpoint, data_root, tmp_path, capsys):
    field, path = checkpoint
    common = ["--data-root", data_root, "--dataset", "lego", "--view", 0, "--out", tmp_path / "x.png"]
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(SystemExit, match="error: .*garbage.pt"):
        run(["--checkpoint", tmp_path / "garbage.pt"] + common, capsys)
    nan = GridField([-1.0] * 3, [1.0] * 3, [16] * 3, n_features=4, hidden=8)
    nan.load_state_dict(field.state_dict())
    with torch.no_grad():
        next(nan.parameters()).view(-1)[0] = float("nan")
    save_field(nan, tmp_path / "nan.pt", {"dataset": "lego"})
    with pytest.raises(SystemExit, match="non-finite \\(NaN or inf\\) weights"):
        run(["--checkpoint", tmp_path / "nan.pt"] + common, capsys)
    assert not (tmp_path / "x.png").exists()
