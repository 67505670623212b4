"""Ray marching for training: samples at a fixed spacing inside a box, and their compositing.

The first functions are pure (tensors in, tensors out), in nerfacc's style: samples are a packed
list of ``m`` (ray, sample) index pairs over ``n`` rays with at most ``n_samples`` samples each.
:func:`render_marched` composes them with a :class:`~nerfloc_core.fields.grid.GridField`, with the
same quadrature as the renderer (:mod:`nerfloc_core.render.compositing`: ``alpha = 1 - exp(-sigma * delta)``,
``T_i = prod_{j<i} (1 - alpha_j + 1e-10)``, the last sample at ``far`` taking the transmittance left).
"""

from __future__ import annotations

import math

import torch

from nerfloc_core.render.compositing import opacity, transmittance
from nerfloc_core.fields.grid import GridField
from nerfloc_core.render.rays import Rays
from nerfloc_core.scene import Camera


def ray_box(origins: torch.Tensor, directions: torch.Tensor, box_min: torch.Tensor, box_max: torch.Tensor,
            near: float, far: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit depths of rays through an axis-aligned box (the slab method), clipped to [near, far].

    ``t0 = max(near, max_k min(a_k, b_k))``, ``t1 = min(far, min_k max(a_k, b_k))`` with
    ``a = (box_min - o) / d``, ``b = (box_max - o) / d``. origins, directions: (n, 3); box_min,
    box_max: (3,). Returns t0, t1: (n,); a ray misses the box when ``t0 >= t1``.

    >>> t0, t1 = ray_box(torch.tensor([[0., 0., -5.]]), torch.tensor([[0., 0., 1.]]), -torch.ones(3), torch.ones(3), 2., 6.)
    >>> t0.tolist(), t1.tolist()
    ([4.0], [6.0])
    """
    safe = torch.where(directions.abs() < 1e-9, torch.full_like(directions, 1e-9), directions)
    t_a, t_b = (box_min - origins) / safe, (box_max - origins) / safe
    t0 = torch.minimum(t_a, t_b).amax(dim=-1).clamp(min=near)
    t1 = torch.maximum(t_a, t_b).amin(dim=-1).clamp(max=far)
    return t0, t1


def march(origins: torch.Tensor, directions: torch.Tensor, box_min: torch.Tensor, box_max: torch.Tensor,
          near: float, far: float, step_len: float, jitter: torch.Tensor | None = None):
    """Samples every ``step_len`` (length, not depth) along rays inside a box, between near and far.

    Sample ``j`` of ray ``i`` is at depth ``t0_i + (j + u_i) * step_len / |d_i|`` (``u`` = jitter,
    or 0.5), kept while below ``t1_i`` (:func:`ray_box`). origins, directions: (n, 3); jitter: (n,)
    in [0, 1). Returns ray_idx, sample_idx: (m,) long, points: (m, 3), and n_samples, the samples
    per ray before clipping (``ceil(|box_max - box_min| / step_len) + 1``).

    >>> ray_idx, sample_idx, points, n = march(torch.tensor([[0., 0., -5.]]), torch.tensor([[0., 0., 1.]]),
    ...                                        -torch.ones(3), torch.ones(3), 2., 6., 0.5)
    >>> points[:, 2].tolist(), n
    ([-0.75, -0.25, 0.25, 0.75], 8)
    """
    t0, t1 = ray_box(origins, directions, box_min, box_max, near, far)
    n_samples = int(math.ceil(float((box_max - box_min).norm()) / step_len)) + 1
    offsets = torch.arange(n_samples, dtype=torch.float32)[None, :] + (0.5 if jitter is None else jitter[:, None])
    t = t0[:, None] + offsets * (step_len / directions.norm(dim=-1))[:, None]  # (n, n_samples)
    ray_idx, sample_idx = (t < t1[:, None]).nonzero(as_tuple=True)
    points = origins[ray_idx] + t[ray_idx, sample_idx, None] * directions[ray_idx]
    return ray_idx, sample_idx, points, n_samples


def render_weights(sigma: torch.Tensor, step_len: float, ray_idx: torch.Tensor, sample_idx: torch.Tensor,
                   n_rays: int, n_samples: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights ``w_i = alpha_i T_i`` (m,) of samples spaced ``delta`` = step_len apart, and the
    transmittance left after each ray's samples (n_rays,): the renderer's formula
    (:func:`nerfloc_core.render.compositing.transmittance`) on the samples laid out per ray.

    sigma: (m,) densities at the samples ``(ray_idx, sample_idx)`` (m,), indices below (n_rays, n_samples).

    >>> w, left = render_weights(torch.tensor([1., 0.5]), 1., torch.tensor([0, 0]), torch.tensor([0, 1]), 1, 2)
    >>> [round(v, 4) for v in w.tolist()], [round(v, 4) for v in left.tolist()]
    ([0.6321, 0.1447], [0.2231])
    """
    alpha = opacity(sigma * step_len)
    padded = alpha.new_zeros(n_rays, n_samples).index_put((ray_idx, sample_idx), alpha)
    left = transmittance(padded)
    return alpha * left[ray_idx, sample_idx], left[:, -1]


def accumulate(values: torch.Tensor, ray_idx: torch.Tensor, n_rays: int) -> torch.Tensor:
    """Per-ray sums ``sum_{i on ray r} v_i`` of sample values (m, ...) on rays ray_idx (m,): (n_rays, ...).

    >>> accumulate(torch.tensor([1., 2., 4.]), torch.tensor([0, 0, 2]), 3).tolist()
    [3.0, 0.0, 4.0]
    """
    return values.new_zeros(n_rays, *values.shape[1:]).index_add(0, ray_idx, values)


def render_marched(field: GridField, camera: Camera, rays: Rays, step_voxels: float, weight_threshold: float,
                   jitter: torch.Tensor | None = None) -> torch.Tensor:
    """Colours (n, 3) of rays (n) marched through the field's box every ``step_voxels`` of its
    smallest voxel (differentiable when grad is enabled).

    A no-grad density pass finds the samples with weight above ``weight_threshold``; only those
    are evaluated (again, with grad) and composited, plus the last sample at ``far``
    (:func:`last_sample_weight`) and a white background where the camera has one.
    """
    step_len = float(field.voxel_size.min()) * step_voxels
    ray_idx, sample_idx, points, n_samples = march(rays.origins, rays.directions, field.bbox_min, field.bbox_max,
                                                   camera.near, camera.far, step_len, jitter)
    coords = field.normalise(points)
    with torch.no_grad():
        sigma = field.density_at(coords)
        keep = (render_weights(sigma, step_len, ray_idx, sample_idx, len(rays), n_samples)[0]
                > weight_threshold).nonzero()[:, 0]
    ray_idx, sample_idx, coords = ray_idx[keep], sample_idx[keep], coords[keep]
    sigma = field.density_at(coords) if torch.is_grad_enabled() else sigma[keep]
    rgb = field.colour_at(coords, rays.view_dirs[ray_idx])
    weight, left = render_weights(sigma, step_len, ray_idx, sample_idx, len(rays), n_samples)
    colour = accumulate(weight[:, None] * rgb, ray_idx, len(rays))
    far_coords = field.normalise(rays.origins + camera.far * rays.directions)  # the renderer's last sample
    far_weight = last_sample_weight(field, far_coords, left)
    colour = colour + far_weight[:, None] * far_colour(field, far_coords, rays.view_dirs, far_weight)
    if camera.white_background:
        colour = colour + (1.0 - (accumulate(weight, ray_idx, len(rays)) + far_weight))[:, None]
    return colour


def last_sample_weight(field: GridField, far_coords: torch.Tensor, left: torch.Tensor) -> torch.Tensor:
    """(n,) weight of the renderer's last sample, at ``far`` (box coords (n, 3)): its spacing is 1e10,
    so it takes all the transmittance left (``left``, (n,)) wherever
    the field has density there. Outside the field's box (object scenes) it is 0; in NDC the box
    reaches the far plane, so what a forward-facing ray sees beyond every sample is the colour
    there, in training as in :mod:`nerfloc_core.render.renderer`."""
    with torch.no_grad():
        opaque = (field.density_at(far_coords) > 0).float()
    return opaque * left


def far_colour(field: GridField, far_coords: torch.Tensor, view_dirs: torch.Tensor, far_weight: torch.Tensor
               ) -> torch.Tensor:
    """(n, 3) colour at box coords (n, 3), evaluated only where ``far_weight`` (n,) is non-zero."""
    hit = (far_weight.detach() > 0).nonzero()[:, 0]
    rgb = torch.zeros(far_coords.shape[0], 3)
    if hit.numel():
        rgb = rgb.index_copy(0, hit, field.colour_at(far_coords[hit], view_dirs[hit]))
    return rgb
