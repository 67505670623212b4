"""Empty-space skipping: the occupancy grid never drops a sample with density, renders and trial
outcomes equal the dense evaluation, and the paper's forward-pass count is unchanged."""

from __future__ import annotations

import math

import pytest
import torch

from nerfloc_core.datasets import procedural
from nerfloc_core.render.backend import CPU_CHUNK_POINTS, NATIVE_CHUNK_POINTS, SKIPPING_CHUNK_POINTS, render_backend
from nerfloc_core.fields.grid import GridField, inverse_softplus
from nerfloc_core.localise import TrialConfig, run_trial, run_trials_batched
from nerfloc_core.render.occupancy import OccupancyGrid
from nerfloc_core.render.renderer import render_pixels
from nerfloc_core.render.rays import image_pixels

COLOUR_TOLERANCE = 1e-5  # largest difference in a rendered colour channel (values in [0, 1])
CHUNK_TOLERANCE = 1e-6  # another chunk size can round the colour MLP's products differently (1 ulp, 6e-8, measured)


def baked_field(dataset, resolution=40) -> GridField:
    """A GridField holding a procedural scene's exact field at its vertices (density and colour)."""
    box = ([-1.2, -1.2, -0.1], [1.2, 1.2, 1.4]) if not dataset.camera.ndc else ([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    field = GridField(*box, [resolution] * 3, n_features=4, hidden=8)
    exact = procedural.exact_field(dataset)
    axes = [torch.linspace(lo, hi, resolution) for lo, hi in zip(*box)]
    zz, yy, xx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    vertices = torch.stack([xx, yy, zz], -1).reshape(-1, 3)
    rgb, sigma = exact(vertices, torch.zeros_like(vertices))
    raw = torch.tensor([inverse_softplus(max(float(s) / field.density_scale, 1e-12)) for s in sigma])
    with torch.no_grad():
        field.density.copy_((raw - field.density_shift).reshape(1, 1, *zz.shape))
        logits = torch.logit(rgb.clamp(0.02, 0.98))
        field.features[0, :3].copy_(logits.t().reshape(3, *zz.shape))
    return field


@pytest.fixture(scope="module", params=["object", "forward"])
def scene(request):
    torch.set_num_threads(1)
    dataset = procedural.load_procedural(resolution=48, n_test=3, splits=("test",), forward=request.param == "forward")
    return dataset, baked_field(dataset)


def without_skipping(monkeypatch):
    monkeypatch.setattr(GridField, "occupancy_grid", lambda self: None)


def test_skipping_renders_the_same_colours_with_fewer_evaluations(scene, monkeypatch):
    dataset, field = scene
    poses, pixels = dataset.poses["train"][:6], image_pixels(dataset.camera)[::7]
    skipped = render_pixels(field, dataset.camera, poses, pixels, n_pts=32)
    without_skipping(monkeypatch)
    full = render_pixels(field, dataset.camera, poses, pixels, n_pts=32)
    assert (skipped.rgb - full.rgb).abs().max() <= COLOUR_TOLERANCE
    assert skipped.points_queried == full.points_queried == full.points_evaluated == 6 * len(pixels) * 32
    assert skipped.points_evaluated < 0.8 * skipped.points_queried


def test_render_chunks_are_larger_where_empty_space_is_skipped_or_the_kernel_renders_with_the_same_colours(scene):
    dataset, field = scene
    skipping, backend = field.occupancy_grid() is not None, render_backend(field, "cpu")
    torch_chunk = SKIPPING_CHUNK_POINTS if skipping else CPU_CHUNK_POINTS
    assert backend.chunk_points(field) == (NATIVE_CHUNK_POINTS if backend.name == "native" else torch_chunk)
    poses, pixels = dataset.poses["test"][:3], image_pixels(dataset.camera)[::3]
    with torch.no_grad():  # as trials render
        default = render_pixels(field, dataset.camera, poses, pixels, n_pts=32)
        small = render_pixels(field, dataset.camera, poses, pixels, n_pts=32, chunk_points=4096)
    assert (default.rgb - small.rgb).abs().max() <= CHUNK_TOLERANCE, (default.rgb - small.rgb).abs().max()
    assert default.points_evaluated == small.points_evaluated


def test_no_sample_with_density_lies_outside_the_occupied_cells(scene):
    dataset, field = scene
    generator = torch.Generator().manual_seed(0)
    origins = torch.randn(3000, 3, generator=generator) * 2.0
    directions = torch.randn(3000, 3, generator=generator)
    depths = torch.rand(3000, 24, generator=generator).sort(dim=1).values * 4.0
    rays, samples = field.occupancy_grid().samples(origins, directions, depths)
    points = origins[:, None] + directions[:, None] * depths[..., None]
    with torch.no_grad():
        _, sigma = field(points.reshape(-1, 3), torch.zeros(points.numel() // 3, 3))
    kept = torch.zeros(3000, 24, dtype=torch.bool)
    kept[rays, samples] = True
    assert (sigma.reshape(3000, 24) > 0).sum() > 100
    assert not ((sigma.reshape(3000, 24) > 0) & ~kept).any()


def test_trial_outcomes_are_identical_with_and_without_skipping(scene, monkeypatch):
    dataset, field = scene
    configs = [TrialConfig(dataset=dataset.name, sampler=s, mode=m, n_poses=12, n_pixels=90, n_pts=16, iterations=6,
                           seed=i) for i, (s, m) in enumerate([("MSERrand", "pixel"), ("rand", "patch"), ("ORB", "pixel")])]
    skipped = [run_trial(c, field, dataset) for c in configs]
    batched = run_trials_batched(configs, field, dataset)
    without_skipping(monkeypatch)
    full = [run_trial(c, field, dataset) for c in configs]
    for a, b, c in zip(skipped, batched, full):
        assert a.error_pct == b.error_pct == c.error_pct
        assert a.top_poses == c.top_poses and a.pixels == c.pixels
        assert a.forward_passes == c.forward_passes == c.points_evaluated
        assert a.points_evaluated == b.points_evaluated < a.forward_passes


def test_the_occupancy_cache_follows_in_place_changes_of_the_density(scene):
    _, field = scene
    field = GridField(**field.config()).requires_grad_(False)
    with torch.no_grad():
        field.density.fill_(-30.0)
    assert not field.occupancy_grid().occupied.any()
    with torch.no_grad():
        field.density[0, 0, 5, 6, 7] = 10.0
    occupied = field.occupancy_grid().occupied
    assert occupied.any() and occupied[5, 6, 7] and not occupied[20, 20, 20]


def test_a_ray_outside_the_box_has_no_samples():
    grid = OccupancyGrid(torch.zeros(3), torch.ones(3), torch.ones(2, 2, 2, dtype=torch.bool))
    origins = torch.tensor([[0.5, 0.5, -1.0], [5.0, 5.0, -1.0], [0.5, 0.5, -1.0]])
    directions = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    depths = torch.linspace(0.0, 3.0, 7).expand(3, 7)
    rays, samples = grid.samples(origins, directions, depths)
    assert rays.tolist() == [0, 0, 0] and samples.tolist() == [2, 3, 4]  # depths 1.0, 1.5, 2.0
    assert math.isclose(float(depths[0, 4]), 2.0)
