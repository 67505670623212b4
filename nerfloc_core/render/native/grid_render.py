"""ctypes binding of ``grid_render.c``: a grid field's rays rendered in one native pass."""

from __future__ import annotations

import ctypes
import functools
import warnings

import torch

from nerfloc_core.render import native

_pointer, _i64, _f32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float


class GridFieldArgs(ctypes.Structure):
    """The C kernel's ``GridField``: pointers into the tensors of :func:`render_rays`. Its layout is
    checked against the library's own (:func:`layout_problem`) before the kernel is used."""

    _fields_ = [("table", _pointer), ("width", _i64), ("n_features", _i64), ("hidden", _i64),
                ("shape", _i64 * 3), ("low", _f32 * 3), ("scale", _f32 * 3), ("density_scale", _f32),
                ("density_shift", _f32), ("min_sigma", _f32), ("occupied", _pointer), ("w1", _pointer),
                ("w2", _pointer), ("b2", _pointer), ("w3", _pointer), ("b3", _pointer)]


def c_layout(lib: ctypes.CDLL) -> tuple[int, list[tuple[str, int, int]]]:
    """``GridField``'s size and its members' (name, offset, size), in order, as the library was built."""
    lib.grid_field_size.restype = lib.grid_field_members.restype = _i64
    lib.grid_field_member.restype = ctypes.c_char_p
    lib.grid_field_member.argtypes = [_i64, ctypes.POINTER(_i64), ctypes.POINTER(_i64)]
    members = []
    for i in range(lib.grid_field_members()):
        offset, size = _i64(), _i64()
        name = lib.grid_field_member(i, ctypes.byref(offset), ctypes.byref(size))
        members.append((name.decode(), offset.value, size.value))
    return lib.grid_field_size(), members


def binding_layout(structure: type[ctypes.Structure]) -> tuple[int, list[tuple[str, int, int]]]:
    """The same of a ctypes ``structure``."""
    members = [(name, getattr(structure, name).offset, getattr(structure, name).size)
               for name, *_ in structure._fields_]
    return ctypes.sizeof(structure), members


def layout_problem(lib: ctypes.CDLL, structure: type[ctypes.Structure]) -> str | None:
    """How ``structure`` differs from the library's ``GridField`` (its first differing member, else
    the struct's size), or None where they agree: the same members, in order, at the same offsets,
    of the same sizes."""
    if not hasattr(lib, "grid_field_size"):
        return "the library does not report GridField's layout"
    (c_size, c_members), (py_size, py_members) = c_layout(lib), binding_layout(structure)
    for i in range(max(len(c_members), len(py_members))):
        c_member = c_members[i] if i < len(c_members) else None
        py_member = py_members[i] if i < len(py_members) else None
        if c_member != py_member:
            return (f"GridField's member {i} is {describe(c_member)} in grid_render.c but "
                    f"{describe(py_member)} in {structure.__name__}")
    if c_size != py_size:
        return f"GridField is {c_size} bytes in grid_render.c but {py_size} in {structure.__name__}"
    return None


def describe(member: tuple[str, int, int] | None) -> str:
    """A member (name, offset, size) in words."""
    if member is None:
        return "missing"
    name, offset, size = member
    return f"'{name}' at offset {offset} ({size} bytes)"


@functools.cache
def layout_agrees(lib: ctypes.CDLL, structure: type[ctypes.Structure]) -> bool:
    """Whether ``structure`` is the library's ``GridField`` (:func:`layout_problem`); where it is
    not, one warning naming the member, and the torch path runs: a drifted layout is never passed
    to the kernel."""
    problem = layout_problem(lib, structure)
    if problem is not None:
        warnings.warn(f"native kernel grid_render: {problem}; using the torch path", RuntimeWarning, stacklevel=2)
    return problem is None


def loaded():
    """The loaded ``render_rays`` function, or None where the kernel cannot be built here or its
    ``GridField`` is not laid out as :class:`GridFieldArgs` (:func:`layout_agrees`)."""
    lib = native.library("grid_render", "render_rays")
    if lib is None or not layout_agrees(lib, GridFieldArgs):
        return None
    return typed(lib.render_rays)


def typed(function):
    """A library's ``render_rays`` with its C signature, as :func:`render_rays` calls it."""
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
