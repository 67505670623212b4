"""Blender and LLFF loaders against known figures of the staged lego and fern scenes."""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest
import torch

from nerfloc_core.datasets import DatasetError, load_dataset, resolve_data_root
from nerfloc_core.datasets.blender import load_blender
from nerfloc_core.datasets.llff import load_llff
from nerfloc_core.render.rays import pixel_rays

LEGO_FOCAL_200 = 0.5 * 200 / math.tan(0.5 * 0.6911112070083618)  # 277.7778 px
FERN_FOCAL_8 = 3260.526 / 8  # full-size focal from poses_bounds.npy, over the factor


@pytest.fixture(scope="module")
def lego(data_root):
    return load_dataset("lego", data_root=data_root)


@pytest.fixture(scope="module")
def fern(data_root):
    return load_dataset("fern", data_root=data_root)


def test_lego_camera_splits_and_images(lego):
    assert lego.camera.focal == pytest.approx(LEGO_FOCAL_200, rel=1e-6)
    assert (lego.camera.height, lego.camera.width, lego.camera.near, lego.camera.far) == (200, 200, 2.0, 6.0)
    assert lego.camera.white_background and not lego.camera.ndc and lego.kind == "object"
    assert {s: v.shape[0] for s, v in lego.images.items()} == {"train": 100, "val": 25, "test": 25}
    assert lego.names["test"][:3] == ["r_0", "r_8", "r_16"]
    assert lego.images["train"].dtype == torch.float32 and lego.images["train"].shape[1:] == (200, 200, 3)
    assert torch.equal(lego.images["test"][0, 0, 0], torch.ones(3))  # transparent corner -> white


def test_lego_rgba_is_composited_on_white(lego, data_root):
    raw = cv2.imread(str(data_root / "nerf_synthetic/lego/test/r_0.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 255
    rgb, alpha = raw[..., [2, 1, 0]], raw[..., 3:]
    assert 0.1 < alpha.mean() < 0.9  # the test has both object and background
    np.testing.assert_allclose(lego.images["test"][0].numpy(), rgb * alpha + 1 - alpha, atol=1e-6)


def test_lego_poses_match_json_and_look_at_the_origin(lego, data_root):
    frames = json.loads((data_root / "nerf_synthetic/lego/transforms_train.json").read_text())["frames"]
    np.testing.assert_allclose(lego.poses["train"][0].numpy(), np.array(frames[0]["transform_matrix"]), atol=1e-7)
    np.testing.assert_allclose(lego.poses["train"][0, :3, 3].numpy(), [-0.05379832, 3.8454704, 1.2080823], atol=1e-6)
    poses = torch.cat(list(lego.poses.values()))
    centre = torch.tensor([[lego.camera.height // 2, lego.camera.width // 2]])
    origins, directions = pixel_rays(lego.camera, poses, centre)
    origins, directions = origins[:, 0], directions[:, 0] / directions[:, 0].norm(dim=-1, keepdim=True)
    assert torch.allclose(origins.norm(dim=-1), torch.full((150,), 4.0311), atol=1e-3)
    closest = origins - (origins * directions).sum(-1, keepdim=True) * directions  # nearest point to the origin
    assert closest.norm(dim=-1).max() < 1e-4  # the centre ray of every view passes through the origin


def test_blender_downscale_any_resolution(data_root):
    small = load_blender(data_root / "nerf_synthetic/lego", downscale=4, splits=("test",))
    assert (small.camera.height, small.camera.width) == (50, 50)
    assert small.camera.focal == pytest.approx(LEGO_FOCAL_200 / 4, rel=1e-6)
    assert list(small.images) == ["test"] and small.images["test"].shape == (25, 50, 50, 3)


def test_fern_intrinsics_splits_and_ndc(fern):
    camera = fern.camera
    assert (camera.height, camera.width) == (378, 504)
    assert camera.focal == pytest.approx(FERN_FOCAL_8, rel=1e-6)
    assert camera.ndc and (camera.near, camera.far) == (0.0, 1.0) and not camera.white_background
    assert fern.kind == "forward" and fern.max_distance == 2.0
    assert fern.names["test"] == ["image000", "image008", "image016"]
    assert fern.images["train"].shape == (17, 378, 504, 3) and fern.poses["train"].shape == (17, 4, 4)


def test_fern_poses_are_recentred_forward_facing(fern):
    poses = torch.cat([fern.poses["train"], fern.poses["test"]]).double()
    assert poses[:, :3, 3].mean(0).abs().max() < 1e-6  # recentred on the average position
    back = poses[:, :3, 2].sum(0)
    assert torch.allclose(back / back.norm(), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), atol=1e-6)
    assert poses[:, 2, 2].min() > 0.95  # every camera looks down -z, towards the scene
    rotations = poses[:, :3, :3]
    eye = torch.eye(3, dtype=torch.float64).expand_as(rotations)
    assert torch.allclose(rotations.transpose(1, 2) @ rotations, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(rotations), torch.ones(20, dtype=torch.float64), atol=1e-5)


def test_fern_bounds_rescaled_without_ndc(data_root):
    scene = load_llff(data_root / "nerf_llff_data/fern", ndc=False)
    bounds = np.load(data_root / "nerf_llff_data/fern/poses_bounds.npy")[:, 15:]
    assert scene.camera.near == pytest.approx(0.9 / 0.75)  # min bound scaled to 1 / 0.75
    assert scene.camera.far == pytest.approx(bounds.max() / (0.75 * bounds.min()))


def test_data_root_precedence(monkeypatch, tmp_path):
    monkeypatch.setenv("NERFLOC_DATA_ROOT", str(tmp_path / "env"))
    assert resolve_data_root(tmp_path / "flag") == tmp_path / "flag"
    assert resolve_data_root() == tmp_path / "env"
    monkeypatch.delenv("NERFLOC_DATA_ROOT")
    assert str(resolve_data_root()) == "data"


def test_missing_dataset_and_unknown_name(tmp_path):
    with pytest.raises(DatasetError, match="nerf_synthetic/lego"):
        load_dataset("lego", data_root=tmp_path)
    with pytest.raises(ValueError, match="unknown dataset 'kitchen'"):
        load_dataset("kitchen", data_root=tmp_path)


@pytest.fixture()
def lego_copy(data_root, tmp_path):
    """A copy of lego's test split only (transforms_test.json and test/)."""
    src = data_root / "nerf_synthetic/lego"
    shutil.copy(src / "transforms_test.json", tmp_path / "transforms_test.json")
    shutil.copytree(src / "test", tmp_path / "test")
    return tmp_path


def test_blender_corrupt_and_missing_files_are_named(lego_copy):
    (lego_copy / "test/r_8.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=r"cannot decode image file: .*test/r_8\.png"):
        load_blender(lego_copy, splits=("test",))
    (lego_copy / "test/r_8.png").unlink()
    with pytest.raises(DatasetError, match=r"image file not found: .*test/r_8\.png"):
        load_blender(lego_copy, splits=("test",))
    (lego_copy / "transforms_test.json").write_text("{\"camera_angle_x\": 0.69, \"frames\": [")
    with pytest.raises(DatasetError, match=r"corrupt transforms file .*transforms_test\.json"):
        load_blender(lego_copy, splits=("test",))
    with pytest.raises(DatasetError, match=r"transforms file not found: .*transforms_train\.json"):
        load_blender(lego_copy)


@pytest.fixture()
def fern_copy(data_root, tmp_path):
    src = data_root / "nerf_llff_data/fern"
    shutil.copy(src / "poses_bounds.npy", tmp_path / "poses_bounds.npy")
    shutil.copytree(src / "images_8", tmp_path / "images_8")
    return tmp_path


def test_llff_count_mismatch_and_corrupt_files_are_named(fern_copy):
    assert load_llff(fern_copy).images["train"].shape[0] == 17  # needs no full-size images/
    with pytest.raises(DatasetError, match=r"image folder not found: .*images_4"):
        load_llff(fern_copy, factor=4)
    (fern_copy / "images_8/image019.png").unlink()
    with pytest.raises(DatasetError, match=r"poses_bounds\.npy has 20 poses but .*images_8 has 19 images"):
        load_llff(fern_copy)
    (fern_copy / "poses_bounds.npy").write_bytes(b"garbage")
    with pytest.raises(DatasetError, match=r"corrupt poses file .*poses_bounds\.npy"):
        load_llff(fern_copy)


def test_llff_depth_bounds_of_zero_are_refused(fern_copy):
    rows = np.load(fern_copy / "poses_bounds.npy")
    rows[3, 15] = 0.0  # 1 / min bound would scale the scene to infinity: nan% errors
    np.save(fern_copy / "poses_bounds.npy", rows)
    with pytest.raises(DatasetError, match=r"depth bounds \(columns 15, 16\) must be positive, got 0 in row 3"):
        load_llff(fern_copy)


@pytest.mark.parametrize("focal", [0.0, -400.0])
def test_llff_focal_lengths_of_zero_or_less_are_refused(fern_copy, focal):
    rows = np.load(fern_copy / "poses_bounds.npy")
    rows[5, 14] = focal  # hwf's focal: rays would divide by it
    np.save(fern_copy / "poses_bounds.npy", rows)
    with pytest.raises(DatasetError, match=rf"poses_bounds.npy: focal lengths \(column 14\) must be positive, "
                                           rf"got {focal:g} in row 5"):
        load_llff(fern_copy)


def _ref_normalize(x):
    return x / np.linalg.norm(x)


def _ref_viewmatrix(z, up, pos):
    vec2 = _ref_normalize(z)
    vec0 = _ref_normalize(np.cross(up, vec2))
    vec1 = _ref_normalize(np.cross(vec2, vec0))
    return np.stack([vec0, vec1, vec2, pos], 1)


def _ref_poses_avg(poses):
    hwf = poses[0, :3, -1:]
    center = poses[:, :3, 3].mean(0)
    return np.concatenate([_ref_viewmatrix(poses[:, :3, 2].sum(0), poses[:, :3, 1].sum(0), center), hwf], 1)


def test_fern_poses_match_nerf_pytorch_load_llff_data(fern, data_root):
    """nerf-pytorch's ``_load_data`` + ``load_llff_data(recenter=True, bd_factor=.75)``, transcribed."""
    poses_arr = np.load(data_root / "nerf_llff_data/fern/poses_bounds.npy")
    poses = poses_arr[:, :-2].reshape([-1, 3, 5]).transpose([1, 2, 0])
    bds = poses_arr[:, -2:].transpose([1, 0])
    poses[2, 4, :] = poses[2, 4, :] * 1.0 / 8
    poses = np.concatenate([poses[:, 1:2, :], -poses[:, 0:1, :], poses[:, 2:, :]], 1)
    poses = np.moveaxis(poses, -1, 0).astype(np.float32)
    bds = np.moveaxis(bds, -1, 0).astype(np.float32)
    sc = 1.0 / (bds.min() * 0.75)
    poses[:, :3, 3] *= sc
    poses_ = poses + 0
    bottom = np.reshape([0, 0, 0, 1.0], [1, 4])
    c2w = np.concatenate([_ref_poses_avg(poses)[:3, :4], bottom], -2)
    bottom = np.tile(np.reshape(bottom, [1, 1, 4]), [poses.shape[0], 1, 1])
    poses = np.linalg.inv(c2w) @ np.concatenate([poses[:, :3, :4], bottom], -2)
    poses_[:, :3, :4] = poses[:, :3, :4]
    expected = poses_[:, :3, :4]
    assert poses_[0, 2, 4] == pytest.approx(FERN_FOCAL_8, rel=1e-6)
    ours = torch.cat([fern.poses["test"][:1], fern.poses["train"][:7], fern.poses["test"][1:2]])  # images 0..8
    np.testing.assert_allclose(ours[:, :3, :4].numpy(), expected[:9], atol=1e-5)
    np.testing.assert_allclose(fern.poses["test"][:, :3, :4].numpy(), expected[::8], atol=1e-5)
