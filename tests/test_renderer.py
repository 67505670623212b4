"""The volume renderer: Eq. 1 quadrature against a hand-computed sum, exact point counts, chunking."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from nerfloc_core.datasets.procedural import ProceduralField, camera_poses, procedural_camera
from nerfloc_core.fields.base import Field
from nerfloc_core.render.renderer import render_image, render_pixels, render_rays
from nerfloc_core.scene import Camera


class ShellField(Field):
    """Density ``sigma`` inside radius ``radius`` of the origin, none outside; colour ``|p| / 10``."""

    def __init__(self, sigma=0.7, radius=4.0):
        super().__init__()
        self.sigma, self.radius = sigma, radius
        self.calls, self.points = 0, 0

    def forward(self, points, view_dirs):
        self.calls += 1
        self.points += points.shape[0]
        distance = points.norm(dim=-1)
        return (distance[:, None] / 10.0).expand(-1, 3), torch.where(distance < self.radius, self.sigma, 0.0)


def expected_colour(field, origin, direction, near, far, n_pts, white):
    """Eq. 1 by hand: C = sum_i T_i (1 - exp(-sigma_i delta_i)) c_i (+ T_N on white), last delta 1e10."""
    colour, transmittance = torch.zeros(3, dtype=torch.float64), 1.0
    for i in range(n_pts):
        t = near + (far - near) * i / (n_pts - 1)
        delta = ((far - near) / (n_pts - 1) if i < n_pts - 1 else 1e10) * direction.norm().item()
        point = (origin + t * direction)[None].double()
        rgb, sigma = field(point, point)
        alpha = 1.0 - math.exp(-sigma.item() * delta)
        colour += transmittance * alpha * rgb[0]
        transmittance *= 1.0 - alpha
    return colour + transmittance if white else colour


@pytest.mark.parametrize("white", [True, False])
def test_quadrature_matches_eq1_by_hand(white):
    camera = Camera(height=10, width=10, focal=10.0, near=2.0, far=6.0, white_background=white)
    field = ShellField()
    origins = torch.tensor([[0.0, 0.0, 0.0], [0.5, -0.2, 0.1], [3.0, 0.0, 0.0]], dtype=torch.float64)
    directions = torch.tensor([[0.0, 0.0, -1.0], [0.3, 1.2, -0.4], [1.0, 0.0, 0.0]], dtype=torch.float64)
    out = render_rays(field, camera, origins, directions, n_pts=9)
    expected = torch.stack([expected_colour(field, o, d, 2.0, 6.0, 9, white) for o, d in zip(origins, directions)])
    assert torch.allclose(out.rgb, expected, atol=1e-8)
    assert out.rgb[2].tolist() == ([1.0] * 3 if white else [0.0] * 3)  # a ray outside the shell sees the background


def test_points_queried_is_exact_and_chunks_do_not_change_colours():
    camera = procedural_camera(40)
    poses = camera_poses(0, 3)["test"]
    pixels = torch.stack([torch.randint(0, 40, (7,)), torch.randint(0, 40, (7,))], dim=-1)
    counting = ShellField(sigma=0.3)
    small = render_pixels(counting, camera, poses, pixels, n_pts=13, chunk_points=50)
    assert small.points_queried == counting.points == 3 * 7 * 13
    assert counting.calls == math.ceil(21 / (50 // 13))  # fixed chunks of 3 rays
    large = render_pixels(ShellField(sigma=0.3), camera, poses, pixels, n_pts=13, chunk_points=10_000)
    assert small.rgb.shape == (3, 7, 3)
    assert torch.allclose(small.rgb, large.rgb, atol=1e-6)


def test_batched_poses_equal_one_pose_at_a_time():
    field, camera = ProceduralField(), procedural_camera(32)
    poses = camera_poses(0, 4)["test"]
    pixels = torch.stack([torch.arange(0, 32, 3), torch.arange(1, 32, 3)], dim=-1)
    with torch.no_grad():
        batched = render_pixels(field, camera, poses, pixels, 32)
        single = torch.stack([render_pixels(field, camera, p[None], pixels, 32).rgb[0] for p in poses])
    assert batched.points_queried == 4 * pixels.shape[0] * 32
    assert torch.allclose(batched.rgb, single, atol=1e-6)


def test_render_image_is_row_major():
    field, camera = ShellField(sigma=0.3), Camera(height=3, width=5, focal=5.0, near=2.0, far=6.0)
    pose = torch.eye(4)
    image = render_image(field, camera, pose, 8)
    pixels = torch.tensor([[2, 4], [0, 1]])
    assert image.shape == (3, 5, 3)
    assert torch.allclose(image[[2, 0], [4, 1]], render_pixels(field, camera, pose[None], pixels, 8).rgb[0])


def test_per_ray_bounds_and_gradients():
    camera = Camera(height=8, width=8, focal=8.0, near=2.0, far=6.0, white_background=True)
    field = ShellField(sigma=0.5)
    origins, directions = torch.zeros(2, 3), torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.6, -0.8]])
    bounded = render_rays(field, camera, origins, directions, 11, near=torch.tensor([1.0, 1.5]),
                          far=torch.tensor([3.0, 5.0]))
    for i, (near, far) in enumerate([(1.0, 3.0), (1.5, 5.0)]):
        other = dataclasses.replace(camera, near=near, far=far)
        assert torch.allclose(bounded.rgb[i], render_rays(field, other, origins[i:i + 1], directions[i:i + 1], 11).rgb[0])

    class Learnable(Field):
        def __init__(self):
            super().__init__()
            self.log_sigma = torch.nn.Parameter(torch.tensor(0.0))

        def forward(self, points, view_dirs):
            return points.abs().clamp(max=1.0), self.log_sigma.exp().expand(points.shape[0])

    learnable = Learnable()
    render_rays(learnable, camera, origins, directions, 11).rgb.sum().backward()
    assert learnable.log_sigma.grad is not None and learnable.log_sigma.grad.abs() > 0


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs an NVIDIA GPU")
def test_cuda_matches_cpu():
    field, camera = ProceduralField(), procedural_camera(32)
    poses = camera_poses(0, 3)["test"]
    pixels = torch.stack([torch.arange(32), torch.arange(32).flip(0)], dim=-1)
    cpu = render_pixels(field, camera, poses, pixels, 64)
    gpu = render_pixels(field.cuda(), camera, poses.cuda(), pixels.cuda(), 64)
    assert gpu.rgb.is_cuda and gpu.points_queried == cpu.points_queried
    assert torch.allclose(gpu.rgb.cpu(), cpu.rgb, atol=1e-4)
