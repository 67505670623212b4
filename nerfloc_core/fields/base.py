"""The one interface every radiance field implements."""

from __future__ import annotations

import torch
from torch import nn


class Field(nn.Module):
    """Maps points and view directions to colour and density.

    forward(points (n, 3), view_dirs (n, 3) unit vectors) -> (rgb (n, 3) in [0, 1], sigma (n,) >= 0).
    Points are in the coordinates the renderer samples in (world, or NDC for forward-facing
    scenes). The field only maps points: :mod:`nerfloc_core.render.backend` chooses how its rays are
    rendered. ``config()`` returns the plain-data constructor arguments, so a checkpoint can
    rebuild the field.
    """

    field_type: str = "field"

    def forward(self, points: torch.Tensor, view_dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def config(self) -> dict:
        return {}

    def occupancy_grid(self):
        """An :class:`~nerfloc_core.render.occupancy.OccupancyGrid` outside whose occupied cells sigma is
        exactly 0 (the renderer then skips those samples), or None where the field does not know."""
        return None
