"""How a field's rays are rendered: one backend per device and field type, chosen here alone.

- ``native``: a :class:`GridField` on the CPU where :func:`nerfloc_core.render.native.use_native` says so
  (``$NERFLOC_NATIVE`` on / off / auto; auto: :func:`measure`'s calibration, cached for this CPU):
  ``native/grid_render.c`` samples, looks up, colours and composites a chunk in one pass. Where it
  cannot (gradients on, sizes beyond the kernel's) the chunk takes the torch path.
- ``torch``: :func:`nerfloc_core.render.compositing.render_samples` samples the field's ``rgb_sigma_fn``
  and composites. A grid field's lookup (:func:`density_and_features`) runs compiled once
  :mod:`nerfloc_core.render.compiling`'s rule says so (on the CPU), eagerly before and on a GPU; other
  fields run their ``forward`` eagerly.

The field only maps points to colour and density; the backend also says how many samples a
render chunk holds.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from nerfloc_core.render import native
from nerfloc_core.render.compositing import RgbSigmaFn, render_samples
from nerfloc_core.fields.base import Field
from nerfloc_core.fields.grid import GridField, colour_on_rays, density_and_features, direction_terms
from nerfloc_core.fields.nerf_mlp import PACKED_ROWS, NeRFMLP
from nerfloc_core.render.native import grid_render

CPU_CHUNK_POINTS = 65536  # samples a render chunk on the CPU unless a field type's backend says otherwise
CUDA_CHUNK_POINTS = 1 << 20  # samples a render chunk on a GPU
# Samples a chunk where a grid's empty space is skipped: 4x the default, so that each lookup still
# gets tens of thousands of points (lego evaluates 12 % of its samples); trials 1.14-1.36x faster on
# lego, identical outcomes (BENCHMARKS.md, "The torch path"). Without skipping the default stays best.
SKIPPING_CHUNK_POINTS = 1 << 18
# Samples a native kernel call (its memory is its groups', not the call's): the kernel orders each
# call's rays so that nearby ones share the table's cache lines, and more of a trial's rays in one call
# share more. Against 65,536 (fern) and 2^18 (lego): fern's paper-setting trial 1.07x, at 500 px 1.11x,
# at 1000 px x 64 pts 1.45x, lego's there 1.25x; 2^21 and 2^23 were slower there (BENCHMARKS.md).
NATIVE_CHUNK_POINTS = 1 << 20
COLOUR_EVERYWHERE = 0.8  # share of samples with sigma > 0 above which a grid colours all (no gather)


@dataclass(frozen=True)
class Backend:
    """name: ``native`` or ``torch``; rgb_sigma_fn(field) -> the field's :data:`RgbSigmaFn`;
    chunk_points(field) -> samples a render chunk; kernel: the loaded native function (native only)."""

    name: str
    rgb_sigma_fn: Callable[[Field], RgbSigmaFn]
    chunk_points: Callable[[Field], int]
    kernel: Callable | None = None

    def render_chunk(self, field: Field, origins: torch.Tensor, directions: torch.Tensor, view_dirs: torch.Tensor,
                     depths: torch.Tensor, white_background: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Colours (n_rays, 3) of rays (n_rays, 3) at depths (n_rays, n_pts), and the samples
        evaluated per ray (n_rays,) long."""
        if self.kernel is not None and not torch.is_grad_enabled():
            out = grid_render.render_rays(*native_arrays(field, view_dirs), origins, directions, depths,
                                          white_background, function=self.kernel)
            if out is not None:
                return out
        return render_samples(self.rgb_sigma_fn(field), origins, directions, view_dirs, depths, white_background,
                              field.occupancy_grid())


def render_backend(field: Field, device: torch.device) -> Backend:
    """The backend that renders ``field`` on ``device`` (:func:`choose_backend`)."""
    return choose_backend(torch.device(device).type, type(field), native.setting())


@functools.cache
def choose_backend(device_type: str, field_type: type, native_setting: str) -> Backend:
    """The one choice of a backend per device type and field class (and ``$NERFLOC_NATIVE``)."""
    if device_type != "cpu":
        return Backend("torch", rgb_sigma_fn=torch_rgb_sigma_fn(field_type), chunk_points=lambda _: CUDA_CHUNK_POINTS)
    if issubclass(field_type, GridField):
        kernel = native_kernel(native_setting)
        return Backend("native" if kernel else "torch", rgb_sigma_fn=grid_rgb_sigma_fn,
                       chunk_points=(lambda _: NATIVE_CHUNK_POINTS) if kernel else grid_chunk_points, kernel=kernel)
    points = PACKED_ROWS if issubclass(field_type, NeRFMLP) else CPU_CHUNK_POINTS
    return Backend("torch", rgb_sigma_fn=field_rgb_sigma_fn, chunk_points=lambda _: points)


def torch_rgb_sigma_fn(field_type: type) -> Callable[[Field], RgbSigmaFn]:
    return grid_rgb_sigma_fn if issubclass(field_type, GridField) else field_rgb_sigma_fn


def native_kernel(native_setting: str) -> Callable | None:
    """The loaded ``render_rays`` of grid_render.c where it should run here (on, or auto and
    :func:`measure` found it faster on this CPU), else None."""
    if native_setting == "off":
        return None
    function = grid_render.loaded()
    return function if function is not None and native.use_native("grid_render", measure) else None


def grid_chunk_points(field: GridField) -> int:
    """SKIPPING_CHUNK_POINTS where empty space is skipped, else CPU_CHUNK_POINTS."""
    return SKIPPING_CHUNK_POINTS if field.occupancy_grid() is not None else CPU_CHUNK_POINTS


def field_rgb_sigma_fn(field: Field) -> RgbSigmaFn:
    """The field's forward at points on rays."""
    return lambda points, rays, view_dirs, samples_per_ray: field(points, view_dirs[rays])


def grid_rgb_sigma_fn(field: GridField) -> RgbSigmaFn:
    """A grid at points on rays. With grad: its forward. Without: density and features in one
    lookup (:func:`density_and_features`), colour only where sigma > 0 (or everywhere, when that is
    at least COLOUR_EVERYWHERE of the samples: the others have weight 0 in any render, and gathering
    them costs more), the view-direction part of the colour MLP once per ray (:func:`colour_on_rays`)."""
    table, corners = field.inference_grids()[1:]
    first, second, last = field.colour_mlp[0], field.colour_mlp[2], field.colour_mlp[4]
    mlp = (first.weight, first.bias, second.weight, second.bias, last.weight, last.bias, field.view_freqs)

    def rgb_sigma(points: torch.Tensor, rays: torch.Tensor, view_dirs: torch.Tensor,
                  samples_per_ray: int | None) -> tuple[torch.Tensor, torch.Tensor]:
        if torch.is_grad_enabled():
            return field(points, view_dirs[rays])
        sigma, features = density_and_features(points, field.box(), table, corners, field.grid_shape(),
                                               field.density_constants(), field.n_features)
        occupied = sigma > 0
        if int(occupied.sum()) >= COLOUR_EVERYWHERE * sigma.numel():
            return colour_on_rays(features, rays, view_dirs, *mlp, samples_per_ray), sigma
        dense = occupied.nonzero()[:, 0]
        rgb = points.new_zeros(points.shape[0], 3)
        return rgb.index_copy_(0, dense, colour_on_rays(features[dense], rays[dense], view_dirs, *mlp)), sigma

    return rgb_sigma


def native_arrays(field: GridField, view_dirs: torch.Tensor) -> tuple:
    """The field's arguments of :func:`grid_render.render_rays` for rays with view directions
    (n_rays, 3): table, shape, box, density constants, occupancy bits (or None), the colour MLP's
    (first-layer feature columns, w2, b2, w3, b3) and the direction terms (n_rays, H)."""
    occupancy, table = field.occupancy_grid(), field.inference_grids()[1]
    first, second, last = field.colour_mlp[0], field.colour_mlp[2], field.colour_mlp[4]
    c = field.n_features
    mlp = (first.weight[:, :c], second.weight, second.bias, last.weight, last.bias)
    ray_terms = direction_terms(view_dirs, first.weight, first.bias, c, field.view_freqs)
    return (table, field.resolution, field.box(), field.density_constants(),
            None if occupancy is None else occupancy.bits, mlp, ray_terms)


def measure(rounds: int = 5) -> tuple[float, float]:
    """CPU seconds (native, torch) of the fastest of ``rounds`` alternating renders, on one thread, of
    2,048 rays x 16 samples through a random grid field of a forward-facing scene's kind: a 38 MB
    table (96 x 96 x 64 vertices, 12 features, 32 hidden units), no empty space to skip. That is
    where the kernel gains least (its time is the table's cache misses), so the kernel runs only
    where it beats torch there. About 1-2 s, most of it making the field."""
    generator = torch.Generator().manual_seed(0)
    field = GridField([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], (96, 96, 64))
    with torch.no_grad():
        field.density.copy_(torch.randn(field.density.shape, generator=generator) * 2.0 - 2.0)
        field.features.copy_(torch.randn(field.features.shape, generator=generator))
        for layer in (field.colour_mlp[0], field.colour_mlp[2], field.colour_mlp[4]):
            layer.weight.copy_(torch.randn(layer.weight.shape, generator=generator) * 0.3)
    origins = torch.rand(2048, 3, generator=generator) * 1.6 - 0.8 - torch.tensor([0.0, 0.0, 1.5])
    directions = torch.nn.functional.normalize(torch.randn(2048, 3, generator=generator) * 0.3
                                               + torch.tensor([0.0, 0.0, 1.0]), dim=-1)
    depths = torch.linspace(0.5, 3.0, 16).expand(2048, 16).contiguous()
    arrays = native_arrays(field, directions)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    native_seconds, torch_seconds = [], []
    try:
        with torch.no_grad():
            for _ in range(rounds + 1):  # the first round warms both up
                start = time.thread_time()
                grid_render.render_rays(*arrays, origins, directions, depths, True, function=grid_render.loaded())
                native_seconds.append(time.thread_time() - start)
                start = time.thread_time()
                render_samples(grid_rgb_sigma_fn(field), origins, directions, directions, depths, True,
                               field.occupancy_grid())
                torch_seconds.append(time.thread_time() - start)
    finally:
        torch.set_num_threads(threads)
    return min(native_seconds[1:]), min(torch_seconds[1:])
