"""Rendering rays, pixels and images of a field (the paper's Eq. 1, :mod:`nerfloc_core.render.compositing`).

The rays go in fixed chunks to the field's render backend (:mod:`nerfloc_core.render.backend`: the native
kernel or torch, chosen once per device and field type).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from nerfloc_core.render.backend import render_backend
from nerfloc_core.render.compositing import sample_depths
from nerfloc_core.fields.base import Field
from nerfloc_core.render.rays import image_pixels, pixel_rays, render_space
from nerfloc_core.scene import Camera


@dataclass
class Rendered:
    """rgb: (..., 3) in [0, 1]; points_queried: the forward passes the paper counts (n_rays * n_pts);
    points_evaluated: those the field actually computed (fewer where empty space was skipped);
    evaluated_per_ray: (n_rays,) the same per ray, where known."""

    rgb: torch.Tensor
    points_queried: int
    points_evaluated: int | None = None
    evaluated_per_ray: torch.Tensor | None = None

    def __post_init__(self):
        if self.points_evaluated is None:
            self.points_evaluated = self.points_queried


def render_rays(field: Field, camera: Camera, origins: torch.Tensor, directions: torch.Tensor, n_pts: int,
                chunk_points: int | None = None, near: torch.Tensor | None = None,
                far: torch.Tensor | None = None) -> Rendered:
    """Render world-space rays; origins, directions: (n_rays, 3). Returns rgb (n_rays, 3).

    The rays are sampled in render space (:func:`nerfloc_core.render.rays.render_space`: NDC for
    forward-facing cameras). Depths run from the camera's near to far
    unless per-ray ``near``, ``far`` (n_rays,) are given (in the space that is sampled). Rays go to
    the field's backend in fixed chunks of ``chunk_points // n_pts`` rays (default: the backend's).
    """
    origins, directions, view_dirs = render_space(camera, origins, directions)
    n_rays = origins.shape[0]
    near = origins.new_full((n_rays,), camera.near) if near is None else near
    far = origins.new_full((n_rays,), camera.far) if far is None else far
    backend = render_backend(field, origins.device)
    if chunk_points is None:
        chunk_points = backend.chunk_points(field)
    rays_per_chunk = max(1, chunk_points // n_pts)
    chunks = [
        backend.render_chunk(field, origins[s:s + rays_per_chunk], directions[s:s + rays_per_chunk],
                             view_dirs[s:s + rays_per_chunk], sample_depths(near[s:s + rays_per_chunk],
                                                                            far[s:s + rays_per_chunk], n_pts),
                             camera.white_background)
        for s in range(0, n_rays, rays_per_chunk)
    ]
    rgb = torch.cat([colour for colour, _ in chunks]) if chunks else origins.new_zeros((0, 3))
    evaluated = torch.cat([count for _, count in chunks]) if chunks else torch.zeros(0, dtype=torch.long)
    return Rendered(rgb=rgb, points_queried=n_rays * n_pts, points_evaluated=int(evaluated.sum()),
                    evaluated_per_ray=evaluated)


def render_pixels(field: Field, camera: Camera, poses: torch.Tensor, pixels: torch.Tensor, n_pts: int,
                  chunk_points: int | None = None) -> Rendered:
    """Render the same pixels from every pose in one batched call.

    poses: (n_poses, 4, 4); pixels: (n_pixels, 2) long (row, col).
    Returns rgb (n_poses, n_pixels, 3) and points_queried = n_poses * n_pixels * n_pts.
    """
    origins, directions = pixel_rays(camera, poses, pixels)
    out = render_rays(field, camera, origins.reshape(-1, 3), directions.reshape(-1, 3), n_pts, chunk_points)
    return Rendered(rgb=out.rgb.reshape(poses.shape[0], pixels.shape[0], 3), points_queried=out.points_queried,
                    points_evaluated=out.points_evaluated)


@torch.no_grad()
def render_image(field: Field, camera: Camera, pose: torch.Tensor, n_pts: int,
                 chunk_points: int | None = None) -> torch.Tensor:
    """Render a whole view: pose (4, 4) -> (height, width, 3)."""
    pixels = image_pixels(camera, device=pose.device)
    out = render_pixels(field, camera, pose[None], pixels, n_pts, chunk_points)
    return out.rgb.reshape(camera.height, camera.width, 3)
