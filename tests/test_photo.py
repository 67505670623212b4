"""Localising a photo: a held-back test view of the procedural scene written to a PNG, at its own
size and at another, localised with no ground truth and compared with the truth the test knows."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from nerfloc_core.cli import localise as localise_cli
from nerfloc_core.datasets import procedural
from nerfloc_core.datasets.images import write_image
from nerfloc_core.localise.metrics import pose_errors
from nerfloc_core.photo import OPENGL_TO_OPENCV, photo_camera
from nerfloc_core.scene import Camera, SceneDataset

RESOLUTION = 64
HELD_BACK = 1  # the test view written to a PNG


@pytest.fixture(scope="module")
def scene() -> SceneDataset:
    torch.set_num_threads(1)
    camera = procedural.procedural_camera(RESOLUTION)
    poses = procedural.camera_poses(100, 3)
    images = {"train": torch.zeros(0, RESOLUTION, RESOLUTION, 3),
              "test": procedural.render_views(procedural.ProceduralField(), camera, poses["test"])}
    return SceneDataset(name="procedural", kind="object", camera=camera, images=images, poses=poses, source="procedural")


@pytest.fixture()
def run(scene, monkeypatch, tmp_path):
    monkeypatch.setattr("nerfloc_core.datasets.load_dataset", lambda *args, **kwargs: scene)

    def run_photo(image, *extra):
        return localise_cli.main(["--dataset", "procedural", "--field", "procedural", "--image", str(image), "--poses", "40",
                              "--pixels", "200", "--pts", "16", "--iterations", "10", "--seed", "0",
                              "--json", str(tmp_path / "pose.json"), "--figure", str(tmp_path / "pose.png"), *extra])
    return run_photo


def test_a_held_back_view_is_localised_near_its_true_pose(scene, run, tmp_path, capsys):
    photo = tmp_path / "view.png"
    write_image(photo, scene.images["test"][HELD_BACK].numpy())
    found = run(photo)
    truth = scene.poses["test"][HELD_BACK].double().numpy()
    errors = pose_errors(truth, np.array([found.pose_opengl]), scene.max_distance)
    assert errors.error_pct < 3.0 and errors.rotation_error_deg < 5.0, errors
    np.testing.assert_allclose(found.pose_opencv, np.array(found.pose_opengl) @ OPENGL_TO_OPENCV)
    assert 0 < found.weight <= 1 and found.spread.error_pct < 5.0 and found.n_top == 5
    saved = json.loads((tmp_path / "pose.json").read_text())
    assert saved["pose_opengl"] == found.pose_opengl and saved["camera"]["width"] == RESOLUTION
    assert (tmp_path / "pose.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "OpenGL axes" in out and "OpenCV axes" in out and "spread of the top 5" in out
    assert found.n_particles == 40 and f"of all 40 final particles: {found.spread_all.error_pct:.3g}%" in out
    assert found.spread_all.error_pct >= found.spread.error_pct * 0.5 and saved["n_particles"] == 40


def test_a_field_with_a_low_recorded_psnr_is_named_in_a_warning():
    from nerfloc_core.photo import psnr_warning

    weak = {"test_psnr": {"marched_1_voxels": 12.2, "n_pts_16": 13.04, "n_pts_64": 13.5}}
    assert "13.04 dB (n_pts_16), below 20 dB" in psnr_warning(weak, 16)
    assert "13.50 dB (n_pts_64)" in psnr_warning(weak, 32)  # not measured at 32: the best recorded
    assert psnr_warning({"test_psnr": {"n_pts_16": 27.0}}, 16) is None and psnr_warning({}, 16) is None


def test_a_larger_photo_of_another_aspect_is_cropped_resized_and_localised(scene, run, tmp_path):
    """The same view rendered at 2x with a wider frame (the focal given): cropped back to the camera's
    square and halved, it is the held-back view again."""
    wide = procedural.procedural_camera(2 * RESOLUTION)
    wide = replace(wide, width=2 * RESOLUTION + 40)  # the same focal: 20 more pixels each side
    image = procedural.render_views(procedural.ProceduralField(), wide, scene.poses["test"][HELD_BACK:HELD_BACK + 1])[0]
    photo = tmp_path / "wide.png"
    write_image(photo, image.numpy())
    found = run(photo, "--focal", str(wide.focal))
    assert found.camera["focal"] == pytest.approx(scene.camera.focal)
    truth = scene.poses["test"][HELD_BACK].double().numpy()
    assert pose_errors(truth, np.array([found.pose_opengl]), scene.max_distance).error_pct < 3.0


def test_the_photo_camera_keeps_the_field_of_view_or_scales_a_given_focal(scene):
    camera = scene.camera
    fitted, crop = photo_camera(camera, (128, 168), None)
    assert crop == (0, 20, 128, 128) and fitted.focal == camera.focal and fitted.width == RESOLUTION
    fitted, _ = photo_camera(camera, (128, 168), 200.0)
    assert fitted.focal == pytest.approx(100.0)
    ndc = Camera(height=48, width=64, focal=76.8, near=0.0, far=1.0, ndc=True)
    assert photo_camera(ndc, (96, 128), 153.6)[0].focal == pytest.approx(76.8)
    with pytest.raises(ValueError, match="NDC at focal 76.8: leave --focal out"):
        photo_camera(ndc, (96, 128), 100.0)


def test_a_missing_or_unreadable_photo_is_an_error_naming_it(run, tmp_path):
    with pytest.raises(SystemExit, match=f"error: image file not found: {tmp_path / 'absent.png'}"):
        run(tmp_path / "absent.png")
    broken = tmp_path / "broken.png"
    broken.write_text("not a picture")
    with pytest.raises(SystemExit, match=f"error: cannot decode image file: {broken}"):
        run(broken)


def test_a_huge_photo_is_refused_before_it_is_decoded(run, tmp_path, monkeypatch):
    import cv2

    from nerfloc_core.datasets import images

    big = tmp_path / "big.png"
    assert cv2.imwrite(str(big), np.zeros((16000, 16000), np.uint8))  # 256 M pixels, a small file
    monkeypatch.setattr(cv2, "imread", lambda *a: pytest.fail("decoded"))
    with pytest.raises(SystemExit, match=f"error: image file {big} .*than the limit {images.MAX_IMAGE_PIXELS:,}"):
        run(big)
    wide = tmp_path / "wide.png"
    assert cv2.imwrite(str(wide), np.zeros((4000, 17000), np.uint8))  # 68 M pixels: below Pillow's own limit
    with pytest.raises(SystemExit, match=f"error: image file {wide} is 17000x4000 = 68,000,000 pixels, more than "
                                         f"the limit {images.MAX_IMAGE_PIXELS:,}"):
        run(wide)


def test_an_unknown_format_is_an_error_naming_it():
    with pytest.raises(SystemExit, match="unknown dataset format 'colmap'"):
        localise_cli.main(["--dataset", "lego", "--format", "colmap", "--checkpoint", "x.pt", "--image", "x.png"])
