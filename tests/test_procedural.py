"""The built-in procedural scene: its exact field, deterministic views, detector behaviour, Blender export."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from nerfloc_core.datasets import load_dataset
from nerfloc_core.datasets.blender import load_blender
from nerfloc_core.datasets.procedural import camera_poses, exact_field, load_procedural, procedural_camera, write_blender
from nerfloc_core.fields.procedural import CUBE, DISCS, EDGE, SIGMA_MAX, ProceduralField, forward_frame, solids
from nerfloc_core.fields.base import Field
from nerfloc_core.render.renderer import render_image


@pytest.fixture(scope="module")
def small():
    return load_procedural(resolution=24, n_train=3, n_test=2)


def test_exact_field_values():
    field = ProceduralField()
    disc_x, disc_y, _, disc_colour = DISCS[0]
    points = torch.tensor([CUBE["centre"], [0.0, 0.0, 3.0], [disc_x, disc_y, 0.1]])
    rgb, sigma = field(points, torch.zeros_like(points))
    assert sigma[0] == pytest.approx(SIGMA_MAX, rel=1e-4) and sigma[2] == pytest.approx(SIGMA_MAX, rel=1e-4)
    assert sigma[1] < 1e-30  # far outside every solid
    assert rgb[0].tolist() in [list(map(pytest.approx, c)) for c in CUBE["colours"]]
    assert torch.allclose(rgb[2], torch.tensor(disc_colour))
    surface = torch.tensor([[0.0, 0.0, 0.2]])  # top of the plate: half density on the boundary
    assert field(surface, surface)[1].item() == pytest.approx(SIGMA_MAX / 2, rel=1e-3)
    assert EDGE < 0.05


def test_dataset_is_deterministic_with_blender_conventions(small):
    again = load_procedural(resolution=24, n_train=3, n_test=2)
    assert torch.equal(small.images["test"], again.images["test"]) and torch.equal(small.poses["train"], again.poses["train"])
    assert small.camera.focal == pytest.approx(0.5 * 24 / np.tan(0.5 * 0.6911112070083618))
    assert (small.camera.near, small.camera.far, small.camera.white_background) == (2.0, 6.0, True)
    assert small.kind == "object" and small.max_distance == 12.0
    assert small.images["train"].shape == (3, 24, 24, 3) and small.images["test"].shape == (2, 24, 24, 3)
    poses = torch.cat([small.poses["train"], small.poses["test"]])
    assert torch.allclose(poses[:, :3, 3].norm(dim=-1), torch.full((5,), 4.0))
    looking = -poses[:, :3, 2]
    assert torch.allclose(looking, -poses[:, :3, 3] / 4.0, atol=1e-6)  # every camera looks at the origin
    assert torch.equal(small.images["test"][:, 0, 0], torch.ones(2, 3))  # the sky is white background


def test_load_dataset_builds_only_requested_splits():
    scene = load_dataset("procedural", resolution=16, n_test=3, splits=("test",))
    assert list(scene.images) == ["test"] and scene.images["test"].shape == (3, 16, 16, 3)


class TexturedMask(Field):
    """Red where the nearest solid is the checkerboard cube or the striped pillar, green elsewhere."""

    def forward(self, points, view_dirs):
        distances, _ = solids(points)
        nearest = distances.min(dim=-1)
        textured = ((nearest.indices == 1) | (nearest.indices == 2)).float()
        rgb = torch.stack([textured, 1.0 - textured, torch.zeros_like(textured)], dim=-1)
        return rgb, SIGMA_MAX * torch.sigmoid(-nearest.values / EDGE)


def test_corner_detector_prefers_texture_and_mser_the_flat_regions():
    camera = procedural_camera(80)
    pose = camera_poses(0, 25)["test"][12]
    with torch.no_grad():
        image = render_image(ProceduralField(), camera, pose, 64)
        mask = render_image(TexturedMask(), dataclasses.replace(camera, white_background=False), pose, 64)
    gray = cv2.cvtColor(np.round(image.numpy() * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    textured = mask[..., 0].numpy() > 0.5
    keypoints = cv2.ORB_create(nfeatures=500, edgeThreshold=8, patchSize=8).detect(gray, None)
    regions, _ = cv2.MSER_create().detectRegions(gray)
    assert len(keypoints) >= 20 and len(regions) >= 20
    orb_on_texture = np.mean([textured[int(k.pt[1]), int(k.pt[0])] for k in keypoints])
    pixels = np.concatenate(regions)
    mser_on_texture = textured[pixels[:, 1], pixels[:, 0]].mean()
    assert 0.1 < textured.mean() < 0.4
    assert orb_on_texture > 0.5 > 0.3 > mser_on_texture


def test_blender_export_round_trip(small, tmp_path):
    folder = write_blender(small, tmp_path / "procedural")
    loaded = load_blender(folder)
    assert loaded.camera.focal == pytest.approx(small.camera.focal, rel=1e-6)
    assert torch.allclose(loaded.poses["test"], small.poses["test"])
    assert (loaded.images["train"] - small.images["train"]).abs().max() <= 0.5 / 255 + 1e-6
    assert loaded.names == small.names


def test_forward_variant_llff_conventions():
    scene = load_dataset("procedural_forward", resolution=16)
    assert scene.kind == "forward" and scene.max_distance == 2.0
    assert scene.camera.ndc and (scene.camera.near, scene.camera.far) == (0.0, 1.0) and not scene.camera.white_background
    assert (scene.camera.height, scene.camera.width, scene.camera.focal) == (12, 16, 1.2 * 16)
    assert scene.names["test"] == ["image000", "image008", "image016"] and scene.images["train"].shape == (17, 12, 16, 3)
    poses = torch.cat([scene.poses["train"], scene.poses["test"]])
    assert torch.equal(poses[:, :3, :3], torch.eye(3).expand(20, 3, 3))  # all look down -z of the frame
    assert poses[:, 2, 3].abs().max() == 0 and poses[:, :2, 3].abs().max() < 0.5
    assert scene.images["test"].min() > 0.05  # the backdrop: every ray hits something


def test_forward_field_inverts_ndc():
    height, width, focal = 12, 16, 1.2 * 16
    field = exact_field(load_procedural(resolution=16, forward=True, splits=("test",)))
    assert field.forward_camera == (height, width, focal)
    frame = torch.tensor([[0.3, -0.2, -1.5], [-1.0, 0.4, -4.0], [0.0, 0.0, -1.0]])
    x, y, z = frame.unbind(-1)
    ndc = torch.stack([-2 * focal / width * x / z, -2 * focal / height * y / z, 1 + 2 / z], dim=-1)
    world_from_frame, scale = forward_frame()
    expected = frame.double() / scale @ torch.tensor(world_from_frame[:3, :3]).T + torch.tensor(world_from_frame[:3, 3])
    assert torch.allclose(field.world_points(ndc).double(), expected, atol=1e-5)
    world = ProceduralField()(expected.float(), expected.float())
    assert torch.allclose(field(ndc, ndc)[1], world[1], atol=1e-3)  # same density where the wall is not nearest


def test_the_one_trial_command_and_a_launch_share_the_procedural_rendering(tmp_path, monkeypatch):
    """The one-trial command rendered the procedural views again at every run."""
    from nerfloc_core.datasets.procedural import rendering_name
    from nerfloc_core.localise import load_trial_dataset
    from orchestrator.fields_cache import scene_for
    from orchestrator.grid import load_grid

    options = {"resolution": 24, "n_train": 4, "n_test": 2}
    grid = load_grid("experiments/quickstart.yaml", [f"datasets=[{{name: procedural, format: procedural, "
                                                     f"options: {{resolution: 24, n_train: 4, n_test: 2, splits: [test]}}}}]"])
    cache = scene_for(grid, grid.datasets[0], "data", str(tmp_path)).dataset_cache
    assert cache == str(tmp_path / rendering_name(splits=["test"], **options))
    first = load_trial_dataset("procedural", cache=tmp_path, **options)
    assert not Path(cache).exists()  # nothing rendered before a view is used
    view = first.images["test"][1]
    assert sorted(p.name for p in Path(cache).iterdir()) == ["test-1.pt"]
    monkeypatch.setattr("nerfloc_core.datasets.procedural.render_views", lambda *a, **k: pytest.fail("rendered again"))
    again = load_trial_dataset("procedural", cache=tmp_path, **options)
    assert torch.equal(view, again.images["test"][1]) and "train" not in again.images
    assert rendering_name(splits=["test"], **options) != rendering_name(splits=["test"], **{**options, "n_test": 3})


def test_lazy_views_are_the_pixels_of_the_split_rendered_at_once(tmp_path):
    """The launch's one-off procedural render drew all 25 test views although trials use a few."""
    from nerfloc_core.datasets.procedural import cached_rendering, load_procedural

    options = {"resolution": 16, "n_train": 3, "n_test": 3, "seed": 2}
    whole = load_procedural(splits=("test",), **options)
    lazy = cached_rendering(tmp_path, splits=("test",), **options)
    assert lazy.images["test"].shape == whole.images["test"].shape and len(lazy.images["test"]) == 3
    assert torch.equal(lazy.poses["train"], whole.poses["train"]) and torch.equal(lazy.poses["test"], whole.poses["test"])
    for view in (2, 0):
        assert torch.equal(lazy.images["test"][view], whole.images["test"][view])
    assert sorted(p.name for p in next(tmp_path.iterdir()).iterdir()) == ["test-0.pt", "test-2.pt"]
    with pytest.raises(IndexError, match=r"one view number in 0..2"):
        lazy.images["test"][3]
    forward = cached_rendering(tmp_path, forward=True, splits=("test",), resolution=16)
    assert torch.equal(forward.images["test"][1], load_procedural(forward=True, splits=("test",), resolution=16).images["test"][1])


def test_a_worker_renders_only_the_views_its_trials_use_before_timing_them(tmp_path, monkeypatch):
    from nerfloc_core.localise import TrialConfig, resolve_query_view
    from orchestrator.fields_cache import scene_for
    from orchestrator.grid import load_grid
    from orchestrator.runner import LocaliseRunner

    grid = load_grid("experiments/quickstart.yaml", ["datasets=[{name: procedural, format: procedural, "
                                                     "options: {resolution: 16, n_train: 4, n_test: 6, splits: [test]}}]"])
    scene = scene_for(grid, grid.datasets[0], "data", str(tmp_path))
    runner = LocaliseRunner(batch_trials=2)
    loaded = runner.load(scene, "cpu")
    assert not Path(scene.dataset_cache).exists()
    trials = [(f"t{seed}", {"dataset": "procedural", "sampler": "rand", "mode": "pixel", "n_poses": 5, "n_pixels": 20,
                            "n_pts": 4, "iterations": 1, "seed": seed}) for seed in (0, 1)]
    outcomes = runner.run(loaded, trials, "cpu")
    assert [o["status"] for o in outcomes] == ["ok", "ok"]
    views = {resolve_query_view(TrialConfig(**params), loaded[1]) for _, params in trials}
    assert sorted(p.name for p in Path(scene.dataset_cache).iterdir()) == sorted(f"test-{v}.pt" for v in views)
