"""The one interface every radiance field implements."""

from __future__ import annotations

import torch
from torch import nn


class Field(nn.Module):
    """Maps points and view directions to colour and density.

    forward(points (n, 3), view_dirs (n, 3) unit vectors) -> (rgb (n, 3) in [0, 1], sigma (n,) >= 0).
    Points are in the coordinates the renderer samples in (world, or NDC for forward-facing
    scenes). ``config()`` returns the plain-data constructor arguments, so a checkpoint can
    rebuild the field.
    """

    field_type: str = "field"
    chunk_points: int = 65536  # points per forward call the renderer uses unless told otherwise

    def forward(self, points: torch.Tensor, view_dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def config(self) -> dict:
        return {}

    def along_rays(self, points: torch.Tensor, rays: torch.Tensor, ray_dirs: torch.Tensor,
                   samples_per_ray: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """forward() at points (m, 3) lying on rays ``rays`` (m,) whose unit view directions are
        ray_dirs (n_rays, 3): what the renderer calls. Fields may use the shared directions, and
        ``samples_per_ray``, given when every ray has that many consecutive samples (``rays`` is
        then ``arange(n_rays).repeat_interleave(samples_per_ray)``)."""
        return self(points, ray_dirs[rays])

    def rendered(self, origins: torch.Tensor, directions: torch.Tensor, view_dirs: torch.Tensor,
                 depths: torch.Tensor, white_background: bool) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Rays rendered by the field itself in one pass, where it can: colours (n_rays, 3) of rays
        (n_rays, 3) at depths (n_rays, n_pts) as the renderer would composite them, and the
        samples evaluated per ray (n_rays,) long; None (the default): the renderer samples the
        field with :meth:`along_rays` and composites."""
        return None

    def occupancy_grid(self):
        """An :class:`~nerfloc_core.occupancy.OccupancyGrid` outside whose occupied cells sigma is
        exactly 0 (the renderer then skips those samples), or None where the field does not know."""
        return None
