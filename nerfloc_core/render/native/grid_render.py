"""ctypes binding of ``grid_render.c``: a grid field's rays rendered in one native pass."""

from __future__ import annotations

import ctypes

import torch

from nerfloc_core.render import native

_pointer, _i64, _f32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float


class GridFieldArgs(ctypes.Structure):
    """The C kernel's ``GridField``: pointers into the tensors of :func:`render_rays`."""

    _fields_ = [("table", _pointer), ("width", _i64), ("n_features", _i64), ("hidden", _i64),
                ("shape", _i64 * 3), ("low", _f32 * 3), ("scale", _f32 * 3), ("density_scale", _f32),
                ("density_shift", _f32), ("min_sigma", _f32), ("occupied", _pointer), ("w1", _pointer),
                ("w2", _pointer), ("b2", _pointer), ("w3", _pointer), ("b3", _pointer)]


def loaded():
    """The loaded ``render_rays`` function, or None where the kernel cannot be built here."""
    lib = native.library("grid_render", "render_rays")
    if lib is None:
        return None
    function = lib.render_rays
    function.restype = ctypes.c_int
    function.argtypes = [ctypes.POINTER(GridFieldArgs), _i64, _i64, _pointer, _pointer, _pointer, _pointer,
                         _pointer, ctypes.c_int, _pointer, _pointer]
    return function


def render_rays(table: torch.Tensor, shape: list[int], box: torch.Tensor, density: torch.Tensor,
                occupied: torch.Tensor | None, mlp: tuple[torch.Tensor, ...], ray_terms: torch.Tensor,
                origins: torch.Tensor, directions: torch.Tensor, depths: torch.Tensor, white_background: bool,
                function=None) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Colours (n_rays, 3) and evaluated samples (n_rays,) long of rays origins, directions
    (n_rays, 3) at depths (n_rays, n_pts) through ``function`` (default: :func:`loaded`), or None
    where the kernel cannot be built here or where the field's sizes are not the kernel's (a
    float32 table; at least 3 and at most 15 features; at most 128 hidden units, a multiple of 4).
    Whether it should run is :mod:`nerfloc_core.render.backend`'s choice.

    table: (vertices, width) density then features; shape: vertices along x, y, z; box: (2, 3)
    corners; density: (3,) scale, shift, min_sigma; occupied: the (nz-1, ny-1, nx-1) cells' bits
    (``OccupancyGrid.bits``) or None (every sample evaluated); mlp: w1 (H, C) the first layer's
    feature columns, w2, b2, w3, b3; ray_terms: (n_rays, H) the first layer's direction term and
    bias per ray.
    """
    function = function or loaded()
    if function is None or table.dtype != torch.float32 or not table.is_contiguous():
        return None
    f32 = [t.detach().to(torch.float32).contiguous() for t in (origins, directions, depths, ray_terms, *mlp)]
    origins, directions, depths, ray_terms, w1, w2, b2, w3, b3 = f32
    norms = directions.norm(dim=-1)
    scale = (2.0 / (box[1] - box[0])).tolist()
    occupied = None if occupied is None else occupied.contiguous()
    args = GridFieldArgs(table.data_ptr(), table.shape[1], w1.shape[1], w1.shape[0], (_i64 * 3)(*shape),
                         (_f32 * 3)(*box[0].tolist()), (_f32 * 3)(*scale), *density.tolist(),
                         None if occupied is None else occupied.data_ptr(), w1.data_ptr(), w2.data_ptr(),
                         b2.data_ptr(), w3.data_ptr(), b3.data_ptr())
    n_rays, n_pts = depths.shape
    colours = origins.new_empty(n_rays, 3)
    evaluated = torch.empty(n_rays, dtype=torch.long)
    status = function(ctypes.byref(args), n_rays, n_pts, origins.data_ptr(), directions.data_ptr(),
                      depths.data_ptr(), norms.data_ptr(), ray_terms.data_ptr(), int(white_background),
                      colours.data_ptr(), evaluated.data_ptr())
    if status == -2:
        raise MemoryError(f"grid_render: no memory for the hits of {n_pts}-sample rays")
    return (colours, evaluated) if status == 0 else None  # -1: sizes beyond the kernel's
