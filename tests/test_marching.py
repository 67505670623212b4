"""The training marcher's pure functions (their docstring examples, and against the renderer's
quadrature), camera projection as the inverse of pixel_rays, and the grid's own geometry."""

from __future__ import annotations

import doctest

import pytest
import torch

import nerfloc_core.render.marching as marching
import nerfloc_core.localise.metrics as metrics
from nerfloc_core.render.compositing import alpha_weights, opacity
from nerfloc_core.datasets.procedural import camera_poses, procedural_camera
from nerfloc_core.fields.grid import GridField
from nerfloc_core.render.rays import image_pixels, pixel_rays, project_points


@pytest.mark.parametrize("module", [marching, metrics])
def test_docstring_examples_hold(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0


def test_weights_sum_to_one_minus_the_transmittance_left():
    sigma = torch.tensor([0.5, 2.0, 1.0, 3.0, 0.25])
    ray_idx, sample_idx = torch.tensor([0, 0, 0, 1, 1]), torch.tensor([0, 1, 2, 0, 1])
    weights, left = marching.render_weights(sigma, 0.1, ray_idx, sample_idx, 2, 3)
    assert torch.allclose(left, torch.exp(-marching.accumulate(sigma * 0.1, ray_idx, 2)))
    assert torch.allclose(marching.accumulate(weights, ray_idx, 2) + left, torch.ones(2))


def test_marching_weights_are_the_renderers():
    """The packed samples of a ray get the weights composite's formula gives them laid out densely."""
    sigma = torch.tensor([0.5, 2.0, 1.0, 3.0, 0.25])
    ray_idx, sample_idx = torch.tensor([0, 0, 0, 1, 1]), torch.tensor([0, 2, 3, 1, 3])
    weights, _ = marching.render_weights(sigma, 0.1, ray_idx, sample_idx, 2, 4)
    dense = torch.zeros(2, 4).index_put((ray_idx, sample_idx), opacity(sigma * 0.1))
    assert torch.equal(weights, alpha_weights(dense)[ray_idx, sample_idx])


def test_march_keeps_samples_inside_the_box_at_the_step():
    origins, directions = torch.tensor([[0.0, 0.0, -5.0], [3.0, 3.0, -5.0]]), torch.tensor([[0.0, 0.0, 2.0]] * 2)
    ray_idx, sample_idx, points, _ = marching.march(origins, directions, -torch.ones(3), torch.ones(3), 0.0, 10.0,
                                                    0.25, torch.zeros(2))
    assert ray_idx.tolist() == [0] * 8  # the second ray misses the box
    assert torch.allclose(points[:, 2], torch.arange(8) * 0.25 - 1.0)  # no jitter: from the entry, 0.25 apart


def test_projection_inverts_pixel_rays():
    camera = procedural_camera(20)
    pose = camera_poses(1, 0)["train"][0]
    pixels = image_pixels(camera)
    origins, directions = pixel_rays(camera, pose[None], pixels)
    found, seen = project_points(camera, pose, (origins + 3.0 * directions)[0])
    assert seen.all() and torch.equal(found, pixels)
    behind, seen = project_points(camera, pose, (origins - directions)[0])
    assert not seen.any() and not behind.any()


def test_occupied_box_surrounds_the_dense_vertices_with_its_margin():
    field = GridField([0.0] * 3, [4.0] * 3, (5, 5, 5), density_scale=1.0, sigma_init=1e-6)
    assert field.occupied_box(1e-3, 0.0) == ([0.0] * 3, [4.0] * 3)  # nothing occupied: the whole box
    with torch.no_grad():
        field.density[0, 0, 2, 1, 3] = 10.0  # vertex z=2, y=1, x=3
    assert field.occupied_box(1e-3, 0.0) == ([2.0, 0.0, 1.0], [4.0, 2.0, 3.0])  # one voxel around, inside the box
    assert torch.equal(field.vertex_positions()[2, 1, 3], torch.tensor([3.0, 1.0, 2.0]))
