"""Empty-space skipping: which samples along rays can have density at all.

An :class:`OccupancyGrid` is a box cut into cells, each marked occupied when the field's density
can be non-zero somewhere in it. A field that knows where it is empty gives one
(``Field.occupancy_grid()``); the renderer then evaluates the field only at the samples in
occupied cells and takes sigma = 0 (no colour, no weight) everywhere else, which is what the
field itself returns there, so the render is unchanged (nerfacc's estimators play this role).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from nerfloc_core.render.compiling import compiled_when_it_pays

BOX_SLACK = 1e-4  # the ray-box interval is widened by this fraction of the box, against rounding


@dataclass(frozen=True)
class OccupancyGrid:
    """box_min, box_max: (3,) corners of the box (x, y, z); occupied: (nz, ny, nx) bool cells."""

    box_min: torch.Tensor
    box_max: torch.Tensor
    occupied: torch.Tensor

    @functools.cached_property
    def bits(self) -> torch.Tensor:
        """(ceil(cells / 8),) uint8: the occupied cells flattened, eight to a byte (cell i is bit
        i % 8 of byte i // 8): a grid small enough to stay in a core's cache."""
        flat = self.occupied.reshape(-1).cpu().numpy()
        return torch.from_numpy(np.packbits(flat, bitorder="little"))

    @property
    def cells(self) -> torch.Tensor:
        """(3,) cells along x, y, z."""
        return self.box_min.new_tensor(tuple(reversed(self.occupied.shape)))

    def box_interval(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Depths (t0, t1), (n_rays,) each, between which ray ``o + t d`` is inside the box
        (widened by ``BOX_SLACK``; t0 > t1 for rays that miss it). origins, directions: (n_rays, 3)."""
        slack = BOX_SLACK * (self.box_max - self.box_min)
        inverse = 1.0 / torch.where(directions == 0, torch.full_like(directions, 1e-30), directions)
        to_min = (self.box_min - slack - origins) * inverse
        to_max = (self.box_max + slack - origins) * inverse
        return torch.minimum(to_min, to_max).amax(dim=-1), torch.maximum(to_min, to_max).amin(dim=-1)

    def samples(self, origins: torch.Tensor, directions: torch.Tensor, depths: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """(ray index, sample index), (m,) each and in row-major order, of the samples
        ``origins + depths * directions`` that lie in occupied cells.

        origins, directions: (n_rays, 3); depths: (n_rays, n_pts).

        Example::

            grid = OccupancyGrid(torch.zeros(3), torch.ones(3), torch.ones(1, 1, 1, dtype=torch.bool))
            rays, samples = grid.samples(torch.tensor([[0.5, 0.5, -1.0]]), torch.tensor([[0.0, 0.0, 1.0]]),
                                         torch.tensor([[0.5, 1.5, 2.5]]))  # -> [0], [1]
        """
        t0, t1 = self.box_interval(origins, directions)
        rays, samples = ((depths >= t0[:, None]) & (depths <= t1[:, None])).nonzero(as_tuple=True)
        keep = in_occupied_cells(rays, samples, origins, directions, depths, self.box_min, self.box_max,
                                 self.occupied, self.cells.long())
        return rays[keep], samples[keep]


@compiled_when_it_pays
def in_occupied_cells(rays: torch.Tensor, samples: torch.Tensor, origins: torch.Tensor, directions: torch.Tensor,
                      depths: torch.Tensor, box_min: torch.Tensor, box_max: torch.Tensor, occupied: torch.Tensor,
                      cells: torch.Tensor) -> torch.Tensor:
    """(m,) bool: whether sample ``samples`` of ray ``rays`` (m,) each, at ``origins + depths *
    directions`` ((n_rays, 3), (n_rays, 3), (n_rays, n_pts)), lies in an occupied cell of the grid
    occupied (nz, ny, nx) bool over [box_min, box_max], cells: (3,) long nx, ny, nz (a sample
    rounded outside the box counts in the nearest cell)."""
    cell_size = (box_max - box_min) / cells
    cell_origins = (origins - box_min) / cell_size
    cell_directions = directions / cell_size
    position = torch.addcmul(cell_origins[rays], cell_directions[rays], depths[rays, samples, None])
    index = position.long().clamp_(min=0).minimum(cells - 1)  # (m, 3) x, y, z
    return occupied.reshape(-1)[(index[:, 2] * cells[1] + index[:, 1]) * cells[0] + index[:, 0]]
