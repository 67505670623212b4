"""Tracking a sequence: the procedural scene's exact field at a small resolution, a path rendered
from it, its views in order and a folder of photos; the motion model; every bad input named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nerfloc_core.cli import track as track_cli
from nerfloc_core.datasets import procedural
from nerfloc_core.datasets.images import write_image
from nerfloc_core.localise import TrialConfig, run_trial
from nerfloc_core.localise.metrics import pose_errors
from nerfloc_core.photo import OPENGL_TO_OPENCV
from nerfloc_core.localise.poses import pose_spherical, spherical_from_pose
from nerfloc_core.scene import SceneDataset
from nerfloc_core.track.tracking import (MotionModel, Sequence, as_particle, path_poses, path_sequence,
                                         prediction, start_particles, track_sequence, view_sequence)

RESOLUTION = 32
SMALL = ["--poses", "12", "--pixels", "40", "--pts", "12", "--iterations", "3"]


@pytest.fixture(scope="module")
def scene() -> SceneDataset:
    torch.set_num_threads(1)
    camera = procedural.procedural_camera(RESOLUTION)
    poses = procedural.camera_poses(100, 4)
    images = {"test": procedural.render_views(procedural.ProceduralField(), camera, poses["test"], n_pts=32)}
    names = {"test": [f"r_{i}" for i in range(4)], "train": [f"r_{i}" for i in range(100)]}
    return SceneDataset(name="procedural", kind="object", camera=camera, images=images, poses=poses, names=names,
                        source="procedural")


@pytest.fixture()
def track(scene, monkeypatch, tmp_path):
    monkeypatch.setattr("nerfloc_core.datasets.load_dataset", lambda *args, **kwargs: scene)

    def run(*flags):
        return track_cli.main(["--dataset", "procedural", "--field", "procedural", *flags])
    return run


def test_a_path_is_tracked_with_small_errors_after_the_first_frame(track, tmp_path, capsys):
    out = tmp_path / "out.json"
    result = track("--frames", "3", "--poses", "20", "--pixels", "60", "--pts", "12", "--iterations", "4",
                   "--first-iterations", "8", "--json", str(out), "--figure", str(tmp_path / "out.png"))
    saved = json.loads(out.read_text())
    assert len(saved["frames"]) == 3 and saved["source"] == "path"
    for frame, kept in zip(result.frames, saved["frames"]):
        assert {"pose_opengl", "pose_opencv", "error_pct", "translation_error_pct", "rotation_error_pct",
                "rotation_error_deg", "forward_passes"} <= set(kept)
        np.testing.assert_allclose(kept["pose_opencv"], np.array(kept["pose_opengl"]) @ OPENGL_TO_OPENCV)
        assert kept["forward_passes"] == frame.forward_passes == frame.iterations * 20 * 60 * 12
    assert [f["iterations"] for f in saved["frames"]] == [8, 4, 4]
    assert max(f["error_pct"] for f in saved["frames"][1:]) < 5.0, [f["error_pct"] for f in saved["frames"]]
    assert saved["frames_lost"] == 0 and saved["mean_error_pct_after_first"] < 5.0
    assert (tmp_path / "out.png").stat().st_size > 10_000
    assert "after the first frame: mean error" in capsys.readouterr().out


def test_later_frames_start_from_the_previous_estimate(scene):
    config = TrialConfig(dataset="procedural", n_poses=8, n_pixels=30, n_pts=8, iterations=2)
    field = procedural.ProceduralField()
    sequence = path_sequence(field, scene, 4, n_pts=32)
    still = track_sequence(config, field, scene, sequence, MotionModel(1.0, 0.0, constant_velocity=False))
    assert still.frames[0].predicted_opengl is None
    for before, frame in zip(still.frames, still.frames[1:]):
        np.testing.assert_allclose(frame.predicted_opengl, before.pose_opengl, atol=1e-9)
    moving = track_sequence(config, field, scene, sequence, MotionModel(1.0, 0.0))
    particles = [as_particle(np.array(f.pose_opengl), "object") for f in moving.frames]
    np.testing.assert_allclose(spherical_from_pose(np.array(moving.frames[3].predicted_opengl)),
                               2 * particles[2] - particles[1], atol=1e-6)


def test_a_given_start_is_the_first_iteration(scene):
    """run_trial's start replaces the drawn particles: with no spread, every one is the prediction."""
    config = TrialConfig(dataset="procedural", n_poses=6, n_pixels=20, n_pts=8, iterations=1, query_view=1)
    predicted = spherical_from_pose(scene.poses["test"][0].double().numpy())
    start = start_particles(predicted, "object", MotionModel(0.0, 0.0), 6, np.random.default_rng(0))
    assert np.allclose(start, predicted)
    result = run_trial(config, procedural.ProceduralField(), scene, start=start)
    expected = pose_errors(scene.poses["test"][1].double().numpy(), pose_spherical(*predicted)[None], 12.0)
    assert result.error_pct == pytest.approx(expected.error_pct, abs=1e-6)
    with pytest.raises(ValueError, match="start has 5 particles"):
        run_trial(config, procedural.ProceduralField(), scene, start=start[:5])


def test_a_seed_gives_the_same_track_and_another_seed_another(track):
    first, again, other = (track("--frames", "2", "--seed", seed, *SMALL) for seed in ("3", "3", "4"))
    assert [f.pose_opengl for f in first.frames] == [f.pose_opengl for f in again.frames]
    assert [f.pose_opengl for f in first.frames] != [f.pose_opengl for f in other.frames]


@pytest.mark.parametrize("flags", [["--resampler", "mcl"], ["--resampler", "cem_smoothed"], ["--mode", "patch"],
                                   ["--sampler", "ORB"], ["--no-velocity"]])
def test_every_trial_setting_works_per_frame(track, flags):
    result = track("--frames", "3", *SMALL, *flags)
    assert len(result.frames) == 3 and all(f.error_pct is not None for f in result.frames)


def test_the_views_in_order_and_a_forward_facing_path():
    scene = procedural.load_procedural(resolution=24, n_train=20, n_test=12, splits=("test",))
    views = view_sequence(scene, "test", n_frames=3, start_view=9)
    assert views.names == ["r_9", "r_10", "r_11"] and torch.equal(views.poses, scene.poses["test"][9:12])
    forward = procedural.load_procedural_forward(resolution=24, splits=())
    field = procedural.exact_field(forward)
    sequence = path_sequence(field, forward, 3, rotation_deg=0.5, translation=0.02, n_pts=16)
    config = TrialConfig(dataset="procedural_forward", n_poses=8, n_pixels=30, n_pts=8, iterations=2)
    result = track_sequence(config, field, forward, sequence, MotionModel(0.5, 0.01))
    assert all(f.error_pct is not None for f in result.frames)


def test_constant_velocity_predicts_a_steady_path_exactly():
    start = pose_spherical(30.0, -30.0, 4.0)
    for kind in ("object", "forward"):
        poses = path_poses(start, kind, 3, 2.0, 0.05)
        before, previous = (as_particle(p, kind) for p in poses[:2])
        np.testing.assert_allclose(prediction(previous, before, kind, MotionModel()), as_particle(poses[2], kind),
                                   atol=1e-9)


def test_a_folder_of_photos_is_tracked_without_ground_truth(scene, track, tmp_path):
    for i in range(2):
        write_image(tmp_path / "frames" / f"f{i}.png", scene.images["test"][i].numpy())
    result = track("--images", str(tmp_path / "frames"), *SMALL, "--json", str(tmp_path / "out.json"))
    saved = json.loads((tmp_path / "out.json").read_text())
    assert [f["name"] for f in saved["frames"]] == ["f0.png", "f1.png"] and result.source.startswith("folder:")
    assert all(f["error_pct"] is None and f["truth_opengl"] is None for f in saved["frames"])
    assert saved["mean_error_pct_after_first"] is None and len(saved["frames"][1]["pose_opencv"]) == 4


@pytest.mark.parametrize("flags, message", [
    (["--frames", "1"], "at least 2 frames, --frames is 1"),
    (["--frames", "0"], "at least 2 frames, --frames is 0"),
    (["--sampler", "MSERrnd"], "unknown sampler 'MSERrnd'"),
    (["--motion-rotation-deg", "-1"], "motion noise rotation_deg must be a number >= 0, got -1.0"),
    (["--motion-translation", "-0.1"], "motion noise translation must be a number >= 0"),
    (["--sequence", "views", "--start-view", "3"], "at least 2 frames: 'test' of 'procedural' from view 3 has 1"),
    (["--sequence", "folder"], "--sequence folder needs --images DIR"),
])
def test_bad_settings_are_errors_naming_them(track, flags, message):
    with pytest.raises(SystemExit) as stop:
        track(*flags, *SMALL)
    assert message in str(stop.value)


def test_bad_folders_are_errors_naming_them(scene, track, tmp_path):
    def fails(folder, message):
        with pytest.raises(SystemExit) as stop:
            track("--images", str(folder), *SMALL)
        assert message in str(stop.value), stop.value

    image = scene.images["test"][0].numpy()
    fails(tmp_path / "missing", "image folder not found")
    (tmp_path / "empty").mkdir()
    fails(tmp_path / "empty", "has 0 images")
    write_image(tmp_path / "one" / "a.png", image)
    fails(tmp_path / "one", "has 1 images")
    write_image(tmp_path / "mixed" / "a.png", image)
    (tmp_path / "mixed" / "notes.txt").write_text("not a frame")
    fails(tmp_path / "mixed", "not images (.png/.jpg/.jpeg): ['notes.txt']")
    write_image(tmp_path / "sizes" / "a.png", image)
    write_image(tmp_path / "sizes" / "b.png", image[:20])
    fails(tmp_path / "sizes", "frames of different sizes: ")
    (tmp_path / "broken").mkdir()
    write_image(tmp_path / "broken" / "a.png", image)
    (tmp_path / "broken" / "b.png").write_bytes(b"not a png")
    fails(tmp_path / "broken", "cannot decode image file")


def test_a_sequence_checks_its_frames(scene):
    camera = scene.camera
    with pytest.raises(ValueError, match="at least 2 frames, s has 1"):
        Sequence(torch.zeros(1, RESOLUTION, RESOLUTION, 3), torch.zeros(1, 4, 4), ["a"], camera, "s")
    with pytest.raises(ValueError, match="frames are 16x32, the camera 32x32"):
        Sequence(torch.zeros(2, RESOLUTION, 16, 3), torch.zeros(2, 4, 4), ["a", "b"], camera, "s")
    with pytest.raises(ValueError, match="leave replicate unset"):
        track_sequence(TrialConfig(dataset="procedural", replicate=1), procedural.ProceduralField(), scene,
                       Sequence(scene.images["test"][:2], scene.poses["test"][:2], ["a", "b"], camera, "s"))
