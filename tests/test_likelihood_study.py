import csv
import math

import numpy as np
import pytest
import torch

from nerfloc_core import likelihood_study
from nerfloc_core.cli import likelihood_study as likelihood_cli
from nerfloc_core.datasets import procedural
from nerfloc_core.scene import SceneDataset


@pytest.fixture(scope="module")
def scene():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # elementwise field work: one thread is faster on a shared 2-core box
    camera = procedural.procedural_camera(48)
    poses = procedural.camera_poses(1, 2)
    images = {"test": procedural.render_views(procedural.ProceduralField(), camera, poses["test"], n_pts=64)}
    yield SceneDataset(name="procedural", kind="object", camera=camera, images=images, poses=poses,
                       source="procedural")
    torch.set_num_threads(threads)


def test_turned_poses_turn_about_the_camera_axis():
    pose = procedural.look_at(np.array([0.0, -4.0, 1.0]))
    turned = likelihood_study.turned_poses(pose, "x", np.array([0.0, 90.0]))
    np.testing.assert_allclose(turned[0], pose)
    np.testing.assert_allclose(turned[1][:3, 0], pose[:3, 0], atol=1e-12)  # the x axis stays
    np.testing.assert_allclose(turned[1][:3, 2], -pose[:3, 1], atol=1e-12)  # the back axis turns to -up
    np.testing.assert_allclose(turned[:, :3, 3], pose[None, :3, 3].repeat(2, 0))


def test_at_width_rescales_images_and_focal(scene):
    half = likelihood_study.at_width(scene, 24)
    assert half.images["test"].shape == (2, 24, 24, 3)
    assert math.isclose(half.camera.focal, scene.camera.focal / 2) and half.camera.height == 24
    assert likelihood_study.at_width(scene, 48) is scene


def test_likelihood_peaks_at_the_true_pose(scene):
    angles = np.arange(-20.0, 21.0, 5.0)
    rows, pixels = likelihood_study.likelihood_curves(procedural.ProceduralField(), scene, 0, ["rand", "ORB", "MSER"],
                                                      300, 32, angles, ["x", "y"])
    assert len(rows) == 3 * 2 * len(angles)
    for sampler in ("rand", "ORB", "MSER"):
        for axis in ("x", "y"):
            curve = [r for r in rows if r["sampler"] == sampler and r["axis"] == axis]
            likelihood = np.array([r["likelihood"] for r in curve])
            assert angles[likelihood.argmax()] == 0.0
            assert likelihood[[0, -1]].max() < 0.5 * likelihood.max()
            assert all(r["n_pixels"] == len(pixels[sampler]) for r in curve)
            np.testing.assert_allclose(likelihood, np.exp(-np.array([r["error"] for r in curve]) / 2.0))


def test_command_line_writes_csv_and_plot(scene, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("nerfloc_core.datasets.load_dataset", lambda *args, **kwargs: scene)
    out = likelihood_cli.main(["--width", "48", "--pixels", "200", "--pts", "16", "--max-angle", "10",
                               "--step", "5", "--samplers", "rand", "MSERrand", "--out", str(tmp_path)])
    with open(out / "likelihood.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * 5 and set(rows[0]) == set(likelihood_study.COLUMNS)
    assert (out / "likelihood.png").stat().st_size > 10_000
    assert "MSERrand (" in capsys.readouterr().out
