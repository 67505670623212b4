"""A fast CPU radiance field: a dense density grid plus a low-dimensional colour-feature grid
decoded with a tiny view-dependent MLP (DVGO-style), in pure PyTorch.

Both grids are sampled trilinearly (``grid_sample``, ``channels_last_3d``) over an axis-aligned
box whose corners are grid vertices. Density is post-activated:
``sigma = density_scale * softplus(raw + density_shift)``, set to exactly 0 below ``min_sigma``
and outside the box. Colour is ``sigmoid(features[:3] + mlp([features, PE(view_dir)]))`` (a diffuse colour plus a
view-dependent residual whose last layer starts at zero), computed only where ``sigma > 0``;
elsewhere ``rgb`` is 0 (it carries no weight in any render).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from nerfloc_core.render.compiling import compiled_when_it_pays
from nerfloc_core.fields.base import Field
from nerfloc_core.fields.nerf_mlp import dense
from nerfloc_core.render.occupancy import OccupancyGrid


WORTH_SKIPPING = 0.9  # occupied share of the cells under which the renderer skips empty ones


def direction_encoding(dirs: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """(n, 3) -> (n, 3 * (1 + 2 * n_freqs)): the directions, then sin and cos at 2^k, k < n_freqs."""
    freqs = 2.0 ** torch.arange(n_freqs, device=dirs.device, dtype=dirs.dtype)
    scaled = (dirs[:, None, :] * freqs[None, :, None]).reshape(dirs.shape[0], 3 * n_freqs)
    return torch.cat([dirs, torch.sin(scaled), torch.cos(scaled)], dim=-1)


def inverse_softplus(y: float) -> float:
    return y + math.log(-math.expm1(-y))


def vertex_positions(bbox_min, bbox_max, resolution) -> torch.Tensor:
    """(nz, ny, nx, 3) world (x, y, z) of the vertices of a grid with ``resolution`` = (nx, ny, nz)
    vertices whose corners are the box's (the grids' (D, H, W) order)."""
    axes = [torch.linspace(float(lo), float(hi), int(n)) for lo, hi, n in zip(bbox_min, bbox_max, resolution)]
    zz, yy, xx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return torch.stack([xx, yy, zz], dim=-1)


def box_coords(points: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """(n, 3) -> (n, 3) coordinates in the box [low, high] scaled to [-1, 1] (grid_sample's
    ``align_corners=True`` frame)."""
    return (points - low) * (2.0 / (high - low)) - 1.0


def softplus_density(raw: torch.Tensor, scale, shift) -> torch.Tensor:
    """``scale * softplus(raw + shift)`` of raw densities (any shape): the density activation."""
    return scale * F.softplus(raw + shift)


def activated_sigma(raw: torch.Tensor, coords: torch.Tensor, scale, shift, min_sigma) -> torch.Tensor:
    """sigma (n,): :func:`softplus_density` of raw densities (n,) at box coords (n, 3), set to
    exactly 0 outside the box and below ``min_sigma``."""
    sigma = softplus_density(raw, scale, shift)
    inside = (coords.abs() <= 1.0).all(dim=-1)
    return torch.where(inside & (sigma >= min_sigma), sigma, torch.zeros_like(sigma))


@compiled_when_it_pays
def density_and_features(points: torch.Tensor, box: torch.Tensor, table: torch.Tensor, corners: torch.Tensor,
                         shape: torch.Tensor, density: torch.Tensor, n_features: int
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """sigma (m,) and features (m, n_features) at points (m, 3): one trilinear interpolation of the
    vertex table (nz * ny * nx, 1 + n_features, padded) as eight weighted rows summed by
    ``embedding_bag``; ``sigma = scale * softplus(raw + shift)``, 0 outside the box and below ``min_sigma``.

    box: (2, 3) the field's corners; corners: (8,) row offsets of a cell's corners from its lowest
    vertex; shape: (3,) long vertices along x, y, z; density: (3,) scale, shift, min_sigma.
    """
    coords = box_coords(points, box[0], box[1])
    cells = shape.to(coords.dtype) - 1.0
    position = (coords + 1.0) * (0.5 * cells)
    low = position.floor().clamp_(min=0).minimum(cells - 1.0)
    fraction = position - low
    low = low.long()
    index = ((low[:, 2] * shape[1] + low[:, 1]) * shape[0] + low[:, 0])[:, None] + corners  # (m, 8)
    x, y, z = fraction.unbind(-1)
    wx, wy, wz = (torch.stack([1.0 - f, f], -1) for f in (x, y, z))
    weights = (wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]).reshape(-1, 8)
    values = F.embedding_bag(index, table, per_sample_weights=weights, mode="sum")
    return activated_sigma(values[:, 0], coords, *density.unbind()), values[:, 1:1 + n_features].contiguous()


def direction_terms(ray_dirs: torch.Tensor, w1: torch.Tensor, b1: torch.Tensor, n_features: int,
                    view_freqs: int) -> torch.Tensor:
    """(n_rays, hidden): the colour MLP's first layer (weight w1 (hidden, C + PE), bias b1) applied to
    the direction encoding of ray_dirs (n_rays, 3), bias included: the part shared by a ray's samples."""
    return F.linear(direction_encoding(ray_dirs, view_freqs), w1[:, n_features:], b1)


def colour_on_rays(features: torch.Tensor, rays: torch.Tensor, ray_dirs: torch.Tensor, w1: torch.Tensor,
                   b1: torch.Tensor, w2: torch.Tensor, b2: torch.Tensor, w3: torch.Tensor, b3: torch.Tensor,
                   view_freqs: int, samples_per_ray: int | None = None) -> torch.Tensor:
    """rgb (m, 3) of the colour MLP (weights w1..w3, biases b1..b3: C + PE -> hidden -> hidden -> 3)
    at samples with features (m, C) on rays ``rays`` (m,) seen along ray_dirs (n_rays, 3):
    ``sigmoid(features[:3] + mlp([features, PE(dir)]))``. The first layer's direction-encoding
    term is computed once per ray, and added by broadcasting when every ray has
    ``samples_per_ray`` consecutive samples (no gather)."""
    c = features.shape[1]
    ray_term = direction_terms(ray_dirs, w1, b1, c, view_freqs)
    if samples_per_ray is None:
        hidden = torch.addmm(ray_term[rays], features, w1[:, :c].t())
    else:
        hidden = dense(features, w1[:, :c].contiguous(), None).view(-1, samples_per_ray, w1.shape[0])
        hidden = hidden.add_(ray_term[:, None]).view(-1, w1.shape[0])
    hidden = dense(hidden.relu_(), w2, b2, relu=True)  # oneDNN's fused ReLU on CPU
    return torch.sigmoid(features[:, :3] + dense(hidden, w3, b3))


class GridField(Field):
    """Dense voxel grids over ``[bbox_min, bbox_max]`` with ``resolution`` = (nx, ny, nz) vertices.

    forward(points (n, 3), view_dirs (n, 3)) -> (rgb (n, 3), sigma (n,)). The density grid
    starts at ``sigma_init`` everywhere, the features at 0.
    """

    field_type = "grid"

    def __init__(self, bbox_min, bbox_max, resolution, n_features: int = 12, hidden: int = 32,
                 view_freqs: int = 4, density_scale: float = 50.0, density_shift: float | None = None,
                 sigma_init: float = 0.5, min_sigma: float = 0.01):
        super().__init__()
        self.register_buffer("bbox_min", torch.as_tensor(bbox_min, dtype=torch.float32).clone())
        self.register_buffer("bbox_max", torch.as_tensor(bbox_max, dtype=torch.float32).clone())
        self.resolution = [int(r) for r in resolution]
        self.n_features, self.hidden, self.view_freqs = n_features, hidden, view_freqs
        self.density_scale, self.min_sigma = float(density_scale), float(min_sigma)
        self.density_shift = (inverse_softplus(sigma_init / density_scale) if density_shift is None
                              else float(density_shift))
        nx, ny, nz = self.resolution
        grid_shape = (nz, ny, nx)  # grid_sample reads (x, y, z) coordinates as (W, H, D)
        self.density = nn.Parameter(torch.zeros(1, 1, *grid_shape).contiguous(memory_format=torch.channels_last_3d))
        self.features = nn.Parameter(
            torch.zeros(1, n_features, *grid_shape).contiguous(memory_format=torch.channels_last_3d))
        in_dim = n_features + 3 * (1 + 2 * view_freqs)
        self.colour_mlp = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                        nn.Linear(hidden, 3))
        nn.init.zeros_(self.colour_mlp[-1].weight)
        nn.init.zeros_(self.colour_mlp[-1].bias)

    def config(self) -> dict:
        return {"bbox_min": self.bbox_min.tolist(), "bbox_max": self.bbox_max.tolist(),
                "resolution": list(self.resolution), "n_features": self.n_features, "hidden": self.hidden,
                "view_freqs": self.view_freqs, "density_scale": self.density_scale,
                "density_shift": self.density_shift, "min_sigma": self.min_sigma}

    @property
    def voxel_size(self) -> torch.Tensor:
        """(3,) spacing of the grid vertices along x, y, z."""
        return (self.bbox_max - self.bbox_min) / (self.bbox_min.new_tensor(self.resolution) - 1)

    def normalise(self, points: torch.Tensor) -> torch.Tensor:
        """(n, 3) -> (n, 3) box coordinates in [-1, 1] (:func:`box_coords`)."""
        return box_coords(points, self.bbox_min, self.bbox_max)

    def sample(self, grid: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        """Trilinear lookup of grid (1, C, nz, ny, nx) at box coords (n, 3): (n, C)."""
        out = F.grid_sample(grid, coords.reshape(1, 1, 1, -1, 3), mode="bilinear", align_corners=True)
        return out.reshape(grid.shape[1], -1).t()

    def density_at(self, coords: torch.Tensor) -> torch.Tensor:
        """sigma (n,) at box coords (n, 3): 0 outside the box and below ``min_sigma``."""
        return self.activate(self.sample(self.density, coords)[:, 0], coords)

    def vertex_positions(self) -> torch.Tensor:
        """(nz, ny, nx, 3) world positions of the grid's vertices (:func:`vertex_positions`)."""
        return vertex_positions(self.bbox_min, self.bbox_max, self.resolution)

    def sigma(self, raw: torch.Tensor) -> torch.Tensor:
        """:func:`softplus_density` of raw densities (any shape) with this field's scale and shift,
        before the ``min_sigma`` cut and the box."""
        return softplus_density(raw, self.density_scale, self.density_shift)

    def vertex_sigma(self) -> torch.Tensor:
        """(nz, ny, nx) :meth:`sigma` at the grid's vertices (no ``min_sigma`` cut)."""
        return self.sigma(self.density[0, 0])

    @torch.no_grad()
    def occupied_box(self, alpha: float, margin: float) -> tuple[list[float], list[float]]:
        """(low, high) corners of the box around the vertices whose alpha over one (smallest) voxel,
        ``1 - exp(-sigma * voxel)``, exceeds ``alpha``, grown by ``margin`` of its size plus one
        voxel and kept inside the field's box; the field's box when none does."""
        voxel = float(self.voxel_size.min())
        occupied = (-torch.expm1(-self.vertex_sigma() * voxel) > alpha).nonzero()  # (k, 3) as (z, y, x)
        if occupied.shape[0] == 0:
            return self.bbox_min.tolist(), self.bbox_max.tolist()
        index_min, index_max = occupied.amin(0).flip(0).float(), occupied.amax(0).flip(0).float()
        low = self.bbox_min + index_min * self.voxel_size
        high = self.bbox_min + index_max * self.voxel_size
        grow = margin * (high - low) + self.voxel_size
        return torch.maximum(low - grow, self.bbox_min).tolist(), torch.minimum(high + grow, self.bbox_max).tolist()

    def activate(self, raw: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        """sigma (n,) from raw densities (n,) at box coords (n, 3) (:func:`activated_sigma`)."""
        return activated_sigma(raw, coords, self.density_scale, self.density_shift, self.min_sigma)

    def colour_at(self, coords: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        """rgb (n, 3) in [0, 1] at box coords (n, 3) seen along unit view_dirs (n, 3)."""
        return self.colour(self.sample(self.features, coords), view_dirs)

    def forward(self, points: torch.Tensor, view_dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        coords = self.normalise(points)
        sigma = self.density_at(coords)
        occupied = (sigma > 0).nonzero()[:, 0]
        rgb = points.new_zeros(points.shape[0], 3)
        return rgb.index_copy(0, occupied, self.colour_at(coords[occupied], view_dirs[occupied])), sigma

    def box(self) -> torch.Tensor:
        """(2, 3): bbox_min, bbox_max."""
        return torch.stack([self.bbox_min, self.bbox_max])

    def grid_shape(self) -> torch.Tensor:
        """(3,) long: vertices along x, y, z."""
        return torch.tensor(self.resolution, device=self.bbox_min.device)

    def density_constants(self) -> torch.Tensor:
        """(3,): density_scale, density_shift, min_sigma, as a tensor, so that one compiled kernel
        serves every field."""
        return self.bbox_min.new_tensor([self.density_scale, self.density_shift, self.min_sigma])

    def occupancy_grid(self) -> OccupancyGrid | None:
        """The cells (between grid vertices) where sigma can be non-zero, grown by one cell; None
        when nearly all are occupied (a forward-facing haze), where testing samples costs more
        than it saves."""
        return self.inference_grids()[0]

    def inference_grids(self) -> tuple[OccupancyGrid | None, torch.Tensor, torch.Tensor]:
        """(occupancy, table, corners), cached until the density or feature grid changes (version
        or storage).

        occupancy: the cells where trilinear interpolation of the density can reach ``min_sigma``
        (its largest corner, plus a margin for rounding), grown by one cell so that a sample
        rounded into a neighbouring cell is still evaluated; everywhere else sigma is exactly 0.
        None when at least WORTH_SKIPPING of the cells are occupied.
        table: (nz * ny * nx, 1 + n_features padded to a multiple of 16) density then features
        (then zeros), one row per vertex.
        corners: (8,) row offsets of a cell's corners from its lowest vertex.
        """
        key = tuple((p.data_ptr(), None if p.is_inference() else p._version) for p in (self.density, self.features))
        if getattr(self, "_inference_key", None) != key:
            with torch.no_grad():
                raw = self.density.detach()
                largest = F.max_pool3d(raw, kernel_size=2, stride=1)
                margin = 1e-5 * F.max_pool3d(raw.abs(), kernel_size=2, stride=1) + 1e-6
                reachable = (self.sigma(largest + margin) >= self.min_sigma).float()
                occupied = F.max_pool3d(reachable, kernel_size=3, stride=1, padding=1)[0, 0] > 0
                table = torch.cat([raw, self.features.detach()], dim=1)[0].permute(1, 2, 3, 0)
                width = -(-table.shape[-1] // 16) * 16  # rows of whole 64-byte cache lines: 12% faster gathers
                table = F.pad(table, (0, width - table.shape[-1]))
                nx, ny, _ = self.resolution
                corners = torch.tensor([(dz * ny + dy) * nx + dx for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)],
                                       device=raw.device)
                worth = occupied.float().mean() < WORTH_SKIPPING
                self._inference = (OccupancyGrid(self.bbox_min.clone(), self.bbox_max.clone(), occupied) if worth
                                   else None, table.reshape(-1, table.shape[-1]).contiguous(), corners)
            self._inference_key = key
        return self._inference

    def colour(self, features: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        """rgb (n, 3) from features (n, C) seen along unit view_dirs (n, 3)."""
        residual = self.colour_mlp(torch.cat([features, direction_encoding(view_dirs, self.view_freqs)], -1))
        return torch.sigmoid(features[:, :3] + residual)

    def __getstate__(self) -> dict:
        state = super().__getstate__()  # the inference cache is rebuilt on first use
        return {k: v for k, v in state.items() if k not in ("_inference", "_inference_key")}

    @torch.no_grad()
    def resampled(self, bbox_min, bbox_max, resolution) -> "GridField":
        """A copy of this field on a new box (inside this one) and resolution: grids resampled
        trilinearly, MLP copied."""
        config = self.config() | {"bbox_min": bbox_min, "bbox_max": bbox_max, "resolution": resolution}
        new = GridField(**config)
        new.colour_mlp.load_state_dict(self.colour_mlp.state_dict())
        vertices = vertex_positions(bbox_min, bbox_max, resolution)
        coords = self.normalise(vertices.reshape(-1, 3)).clamp(-1.0, 1.0)
        for name in ("density", "features"):
            values = self.sample(getattr(self, name), coords)  # (n_vertices, C), zero outside the old box
            grid = values.t().reshape(1, -1, *vertices.shape[:3]).contiguous(memory_format=torch.channels_last_3d)
            getattr(new, name).copy_(grid)
        return new
