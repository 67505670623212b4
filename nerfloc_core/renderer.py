"""Volume rendering of rays with N_pts uniformly spaced samples (the paper's Eq. 1).

The quadrature is nerf-pytorch's coarse pass with ``perturb=0``, ``raw_noise_std=0``,
``N_importance=0``: samples ``t_i = near + (far - near) * i / (N_pts - 1)``, spacings
``delta_i = (t_{i+1} - t_i) * |d|`` with a last spacing of 1e10, ``alpha_i = 1 - exp(-sigma_i delta_i)``,
weights ``w_i = alpha_i * prod_{j<i} (1 - alpha_j + 1e-10)``, colour ``sum_i w_i c_i`` plus
``1 - sum_i w_i`` on a white background.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from nerfloc_core.fields.base import Field
from nerfloc_core.occupancy import OccupancyGrid
from nerfloc_core.rays import image_pixels, pixel_rays, render_space
from nerfloc_core.scene import Camera

CUDA_CHUNK_POINTS = 1 << 20  # points per field call on a GPU; on CPU each field says (``Field.chunk_points``)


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


def sample_depths(near: torch.Tensor, far: torch.Tensor, n_pts: int) -> torch.Tensor:
    """(n_rays, n_pts) uniformly spaced depths from near to far inclusive, no jitter. near, far: (n_rays,)."""
    t = torch.linspace(0.0, 1.0, n_pts, device=near.device, dtype=near.dtype)
    return near[:, None] * (1.0 - t) + far[:, None] * t


def composite(rgb: torch.Tensor, sigma: torch.Tensor, depths: torch.Tensor, ray_norms: torch.Tensor,
              white_background: bool) -> torch.Tensor:
    """Alpha-composite samples along rays.

    rgb: (n_rays, n_pts, 3); sigma: (n_rays, n_pts); depths: (n_rays, n_pts); ray_norms: (n_rays,)
    lengths of the (unnormalised) ray directions. Returns (n_rays, 3).
    """
    deltas = torch.cat([depths[:, 1:] - depths[:, :-1], depths.new_full((depths.shape[0], 1), 1e10)], dim=-1)
    alpha = 1.0 - torch.exp(-sigma * deltas * ray_norms[:, None])
    transmittance = torch.cumprod(
        torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], dim=-1), dim=-1
    )[:, :-1]
    weights = alpha * transmittance
    colour = (weights[..., None] * rgb).sum(dim=-2)
    if white_background:
        colour = colour + (1.0 - weights.sum(dim=-1, keepdim=True))
    return colour


def render_rays(field: Field, camera: Camera, origins: torch.Tensor, directions: torch.Tensor, n_pts: int,
                chunk_points: int | None = None, near: torch.Tensor | None = None,
                far: torch.Tensor | None = None) -> Rendered:
    """Render world-space rays; origins, directions: (n_rays, 3). Returns rgb (n_rays, 3).

    The rays are sampled in render space (:func:`nerfloc_core.rays.render_space`: NDC for
    forward-facing cameras). Depths run from the camera's near to far
    unless per-ray ``near``, ``far`` (n_rays,) are given (in the space that is sampled). Rays go to
    the field in fixed chunks of ``chunk_points // n_pts`` rays (default: ``field.chunk_points``
    on CPU, ``CUDA_CHUNK_POINTS`` on a GPU).
    """
    origins, directions, view_dirs = render_space(camera, origins, directions)
    n_rays = origins.shape[0]
    near = origins.new_full((n_rays,), camera.near) if near is None else near
    far = origins.new_full((n_rays,), camera.far) if far is None else far
    if chunk_points is None:
        chunk_points = CUDA_CHUNK_POINTS if origins.is_cuda else field.chunk_points
    occupancy = field.occupancy_grid()
    rays_per_chunk = max(1, chunk_points // n_pts)
    chunks = [
        render_chunk(field, origins[s:s + rays_per_chunk], directions[s:s + rays_per_chunk],
                     view_dirs[s:s + rays_per_chunk], sample_depths(near[s:s + rays_per_chunk],
                                                                    far[s:s + rays_per_chunk], n_pts),
                     camera.white_background, occupancy)
        for s in range(0, n_rays, rays_per_chunk)
    ]
    rgb = torch.cat([colour for colour, _ in chunks]) if chunks else origins.new_zeros((0, 3))
    evaluated = torch.cat([count for _, count in chunks]) if chunks else torch.zeros(0, dtype=torch.long)
    return Rendered(rgb=rgb, points_queried=n_rays * n_pts, points_evaluated=int(evaluated.sum()),
                    evaluated_per_ray=evaluated)


def render_chunk(field: Field, origins: torch.Tensor, directions: torch.Tensor, view_dirs: torch.Tensor,
                 depths: torch.Tensor, white_background: bool, occupancy: OccupancyGrid | None = None
                 ) -> tuple[torch.Tensor, int]:
    """Colours (n_rays, 3) of rays (n_rays, 3) at depths (n_rays, n_pts), and the points evaluated
    per ray (n_rays,) long.

    With an ``occupancy`` grid only the samples in its occupied cells go to the field; the others
    have sigma 0 and no colour, as the field would return there. A field that renders rays itself
    (``Field.rendered``, a fused native kernel) does all of this in one pass.
    """
    own = field.rendered(origins, directions, view_dirs, depths, white_background)
    if own is not None:
        return own
    if occupancy is None:
        points = origins[:, None, :] + directions[:, None, :] * depths[..., None]  # (n_rays, n_pts, 3)
        rays = torch.arange(depths.shape[0], device=depths.device).repeat_interleave(depths.shape[1])
        rgb, sigma = field.along_rays(points.reshape(-1, 3), rays, view_dirs, samples_per_ray=depths.shape[1])
        rgb, sigma = rgb.reshape(points.shape), sigma.reshape(depths.shape)
    else:
        rays, samples = occupancy.samples(origins, directions, depths)
        points = origins[rays] + directions[rays] * depths[rays, samples, None]  # (m, 3)
        rgb_kept, sigma_kept = field.along_rays(points, rays, view_dirs)
        sigma = depths.new_zeros(depths.shape).index_put_((rays, samples), sigma_kept)
        rgb = depths.new_zeros(*depths.shape, 3).index_put_((rays, samples), rgb_kept)
    colour = composite(rgb, sigma, depths, directions.norm(dim=-1), white_background)
    if occupancy is None:
        return colour, torch.full((depths.shape[0],), depths.shape[1], dtype=torch.long)
    return colour, torch.bincount(rays, minlength=depths.shape[0]).cpu()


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
