"""Volume rendering's quadrature (the paper's Eq. 1), in one place.

nerf-pytorch's coarse pass with ``perturb=0``, ``raw_noise_std=0``, ``N_importance=0``: samples
``t_i = near + (far - near) * i / (N_pts - 1)``, spacings ``delta_i = (t_{i+1} - t_i) * |d|`` with
a last spacing of 1e10, ``alpha_i = 1 - exp(-sigma_i delta_i)``, weights
``w_i = alpha_i * prod_{j<i} (1 - alpha_j + 1e-10)``, colour ``sum_i w_i c_i`` plus ``1 - sum_i w_i``
on a white background. :mod:`nerfloc_core.render.marching` composites its packed samples with the same
:func:`opacity` and :func:`transmittance`. :func:`render_samples` renders a chunk of rays through a field's
``rgb_sigma_fn`` (as nerfacc's ``rendering`` does); ``native/grid_render.c`` computes the same sums.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from nerfloc_core.render.occupancy import OccupancyGrid

# rgb_sigma_fn(points (m, 3), rays (m,) long, view_dirs (n_rays, 3), samples_per_ray) -> rgb (m, 3),
# sigma (m,): a field at points on rays; samples_per_ray is given when every ray has that many
# consecutive samples (rays is then arange(n_rays).repeat_interleave(samples_per_ray)).
RgbSigmaFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, "int | None"], tuple[torch.Tensor, torch.Tensor]]


def sample_depths(near: torch.Tensor, far: torch.Tensor, n_pts: int) -> torch.Tensor:
    """(n_rays, n_pts) uniformly spaced depths from near to far inclusive, no jitter. near, far: (n_rays,)."""
    t = torch.linspace(0.0, 1.0, n_pts, device=near.device, dtype=near.dtype)
    return near[:, None] * (1.0 - t) + far[:, None] * t


def opacity(optical_depth: torch.Tensor) -> torch.Tensor:
    """``alpha = 1 - exp(-sigma * delta)`` of optical depths ``sigma * delta`` (any shape)."""
    return 1.0 - torch.exp(-optical_depth)


def transmittance(alpha: torch.Tensor) -> torch.Tensor:
    """(n_rays, n_pts + 1) ``T_i = prod_{j<i} (1 - alpha_j + 1e-10)`` of opacities alpha (n_rays,
    n_pts); the last column is what is left after every sample."""
    return torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], dim=-1), dim=-1)


def alpha_weights(alpha: torch.Tensor) -> torch.Tensor:
    """(n_rays, n_pts) weights ``w_i = alpha_i T_i`` of opacities alpha (n_rays, n_pts)."""
    return alpha * transmittance(alpha)[:, :-1]


def composite(rgb: torch.Tensor, sigma: torch.Tensor, depths: torch.Tensor, ray_norms: torch.Tensor,
              white_background: bool) -> torch.Tensor:
    """Alpha-composite samples along rays.

    rgb: (n_rays, n_pts, 3); sigma: (n_rays, n_pts); depths: (n_rays, n_pts); ray_norms: (n_rays,)
    lengths of the (unnormalised) ray directions. Returns (n_rays, 3).
    """
    deltas = torch.cat([depths[:, 1:] - depths[:, :-1], depths.new_full((depths.shape[0], 1), 1e10)], dim=-1)
    weights = alpha_weights(opacity(sigma * deltas * ray_norms[:, None]))
    colour = (weights[..., None] * rgb).sum(dim=-2)
    if white_background:
        colour = colour + (1.0 - weights.sum(dim=-1, keepdim=True))
    return colour


def render_samples(rgb_sigma_fn: RgbSigmaFn, origins: torch.Tensor, directions: torch.Tensor,
                   view_dirs: torch.Tensor, depths: torch.Tensor, white_background: bool,
                   occupancy: OccupancyGrid | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Colours (n_rays, 3) of rays (n_rays, 3) at depths (n_rays, n_pts), and the points evaluated
    per ray (n_rays,) long.

    With an ``occupancy`` grid only the samples in its occupied cells go to ``rgb_sigma_fn``; the
    others have sigma 0 and no colour, as the field would return there.
    """
    if occupancy is None:
        points = origins[:, None, :] + directions[:, None, :] * depths[..., None]  # (n_rays, n_pts, 3)
        rays = torch.arange(depths.shape[0], device=depths.device).repeat_interleave(depths.shape[1])
        rgb, sigma = rgb_sigma_fn(points.reshape(-1, 3), rays, view_dirs, depths.shape[1])
        rgb, sigma = rgb.reshape(points.shape), sigma.reshape(depths.shape)
    else:
        rays, samples = occupancy.samples(origins, directions, depths)
        points = origins[rays] + directions[rays] * depths[rays, samples, None]  # (m, 3)
        rgb_kept, sigma_kept = rgb_sigma_fn(points, rays, view_dirs, None)
        sigma = depths.new_zeros(depths.shape).index_put_((rays, samples), sigma_kept)
        rgb = depths.new_zeros(*depths.shape, 3).index_put_((rays, samples), rgb_kept)
    colour = composite(rgb, sigma, depths, directions.norm(dim=-1), white_background)
    if occupancy is None:
        return colour, torch.full((depths.shape[0],), depths.shape[1], dtype=torch.long)
    return colour, torch.bincount(rays, minlength=depths.shape[0]).cpu()
