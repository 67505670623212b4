"""The one compositing formula: the native kernel (native/grid_render.c) composites as
compositing.composite does, on a grid field whose colours and densities are known in closed form."""

from __future__ import annotations

import pytest
import torch

from nerfloc_core.render.backend import native_arrays
from nerfloc_core.render.compositing import composite, sample_depths
from nerfloc_core.fields.grid import GridField
from nerfloc_core.render.native import grid_render

pytestmark = pytest.mark.skipif(grid_render.loaded() is None, reason="the native kernel cannot be built here")
LOW, HIGH = -2.0, 2.0


def linear_field() -> tuple[GridField, torch.Tensor, torch.Tensor]:
    """A grid over [-2, 2]^3 whose raw density and features are linear in z (so that trilinear
    interpolation is exact) and whose colour MLP adds nothing: sigma = 50 softplus(a z + b + shift),
    rgb = sigmoid(c z + d). Returns the field and the (a, b) and (c, d) coefficients (2,), (2, 3)."""
    field = GridField([LOW] * 3, [HIGH] * 3, (5, 5, 9), min_sigma=0.0)
    density, colour = torch.tensor([1.0, 3.0]), torch.tensor([[0.8, -1.0, 0.3], [-0.2, 0.5, 0.1]])
    z = torch.linspace(LOW, HIGH, 9)  # the vertices' z, along the grids' first (D) axis
    with torch.no_grad():
        field.density.copy_((density[0] * z + density[1])[None, None, :, None, None].expand(field.density.shape))
        values = colour[0][:, None] * z + colour[1][:, None]  # (3, nz)
        field.features.zero_()
        field.features[0, :3].copy_(values[:, :, None, None].expand(3, 9, 5, 5))
    return field, density, colour


def known_samples(field, density, colour, points):
    """rgb (n, 3), sigma (n,) of the linear field at points (n, 3) inside its box, in closed form."""
    z = points[:, 2:3].double()
    raw = density[0].double() * z[:, 0] + density[1].double()
    sigma = field.density_scale * torch.nn.functional.softplus(raw + field.density_shift)
    return torch.sigmoid(colour[0].double() * z + colour[1].double()), sigma


@pytest.mark.parametrize("white_background", [True, False])
def test_the_kernel_composites_as_the_python_formula(white_background):
    field, density, colour = linear_field()
    generator = torch.Generator().manual_seed(0)
    n_rays, n_pts = 200, 24
    origins = (torch.rand(n_rays, 3, generator=generator) - 0.5) * 0.5 + torch.tensor([0.0, 0.0, -1.5])
    directions = torch.randn(n_rays, 3, generator=generator) * 0.1 + torch.tensor([0.0, 0.0, 1.0])
    depths = sample_depths(torch.full((n_rays,), 0.05), torch.full((n_rays,), 1.5), n_pts)
    view_dirs = directions / directions.norm(dim=-1, keepdim=True)
    points = origins[:, None] + directions[:, None] * depths[..., None]
    assert ((points > LOW) & (points < HIGH)).all()  # every sample inside the box: none cut
    with torch.no_grad():
        colours, evaluated = grid_render.render_rays(*native_arrays(field, view_dirs), origins, directions, depths,
                                                     white_background)
    rgb, sigma = known_samples(field, density, colour, points.reshape(-1, 3))
    expected = composite(rgb.reshape(n_rays, n_pts, 3), sigma.reshape(n_rays, n_pts), depths.double(),
                         directions.norm(dim=-1).double(), white_background)
    assert torch.equal(evaluated, torch.full((n_rays,), n_pts))
    assert 0.5 < float(sigma.min()) and float((expected - expected.mean(0)).abs().max()) > 0.01  # not trivial
    assert (colours.double() - expected).abs().max() < 1e-5
