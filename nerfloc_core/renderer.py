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
from nerfloc_core.rays import ndc_rays, pixel_rays
from nerfloc_core.scene import Camera

DEFAULT_CHUNK_POINTS = 4096 * 16  # points per field call; small enough to stay in cache for MLPs


@dataclass
class Rendered:
    """rgb: (n_rays, 3) in [0, 1]; points_queried: field forward passes (n_rays * n_pts)."""

    rgb: torch.Tensor
    points_queried: int


def sample_depths(near: float, far: float, n_pts: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(n_pts,) uniformly spaced depths from near to far inclusive, no jitter."""
    t = torch.linspace(0.0, 1.0, n_pts, device=device, dtype=dtype)
    return near * (1.0 - t) + far * t


def composite(rgb: torch.Tensor, sigma: torch.Tensor, depths: torch.Tensor, ray_norms: torch.Tensor,
              white_background: bool) -> torch.Tensor:
    """Alpha-composite samples along rays.

    rgb: (n_rays, n_pts, 3); sigma: (n_rays, n_pts); depths: (n_pts,); ray_norms: (n_rays,)
    lengths of the (unnormalised) ray directions. Returns (n_rays, 3).
    """
    deltas = torch.cat([depths[1:] - depths[:-1], depths.new_full((1,), 1e10)])  # (n_pts,)
    deltas = deltas[None, :] * ray_norms[:, None]  # (n_rays, n_pts)
    alpha = 1.0 - torch.exp(-sigma * deltas)
    transmittance = torch.cumprod(
        torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], dim=-1), dim=-1
    )[:, :-1]
    weights = alpha * transmittance
    colour = (weights[..., None] * rgb).sum(dim=-2)
    if white_background:
        colour = colour + (1.0 - weights.sum(dim=-1, keepdim=True))
    return colour


def render_rays(field: Field, camera: Camera, origins: torch.Tensor, directions: torch.Tensor, n_pts: int,
                chunk_points: int = DEFAULT_CHUNK_POINTS) -> Rendered:
    """Render world-space rays; origins, directions: (n_rays, 3). Returns (n_rays, 3) colours.

    View directions are the normalised world directions; forward-facing cameras then map the
    rays to NDC and sample depths in [near, far] there (nerf-pytorch's order). Rays are sent to
    the field in chunks of about ``chunk_points`` points.
    """
    view_dirs = directions / directions.norm(dim=-1, keepdim=True)
    if camera.ndc:
        origins, directions = ndc_rays(camera, origins, directions)
    depths = sample_depths(camera.near, camera.far, n_pts, device=origins.device, dtype=origins.dtype)
    rays_per_chunk = max(1, chunk_points // n_pts)
    colours = []
    for start in range(0, origins.shape[0], rays_per_chunk):
        o = origins[start:start + rays_per_chunk]
        d = directions[start:start + rays_per_chunk]
        points = o[:, None, :] + d[:, None, :] * depths[None, :, None]  # (rays, n_pts, 3)
        dirs = view_dirs[start:start + rays_per_chunk, None, :].expand_as(points)
        rgb, sigma = field(points.reshape(-1, 3), dirs.reshape(-1, 3))
        colours.append(composite(rgb.reshape(*points.shape[:2], 3), sigma.reshape(points.shape[:2]),
                                 depths, d.norm(dim=-1), camera.white_background))
    rgb = torch.cat(colours) if colours else origins.new_zeros((0, 3))
    return Rendered(rgb=rgb, points_queried=origins.shape[0] * n_pts)


def render_pixels(field: Field, camera: Camera, poses: torch.Tensor, pixels: torch.Tensor, n_pts: int,
                  chunk_points: int = DEFAULT_CHUNK_POINTS) -> Rendered:
    """Render the same pixels from every pose in one batched call.

    poses: (n_poses, 4, 4); pixels: (n_pixels, 2) long (row, col).
    Returns rgb (n_poses, n_pixels, 3) and points_queried = n_poses * n_pixels * n_pts.
    """
    origins, directions = pixel_rays(camera, poses, pixels)
    out = render_rays(field, camera, origins.reshape(-1, 3), directions.reshape(-1, 3), n_pts, chunk_points)
    return Rendered(rgb=out.rgb.reshape(poses.shape[0], pixels.shape[0], 3), points_queried=out.points_queried)


@torch.no_grad()
def render_image(field: Field, camera: Camera, pose: torch.Tensor, n_pts: int,
                 chunk_points: int = DEFAULT_CHUNK_POINTS) -> torch.Tensor:
    """Render a whole view: pose (4, 4) -> (height, width, 3)."""
    from nerfloc_core.rays import image_pixels

    pixels = image_pixels(camera, device=pose.device)
    out = render_pixels(field, camera, pose[None], pixels, n_pts, chunk_points)
    return out.rgb.reshape(camera.height, camera.width, 3)
