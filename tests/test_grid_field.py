"""GridField: outputs, resampling, checkpoint round trips and bad checkpoint files."""

from __future__ import annotations

import json

import pytest
import torch

from nerfloc_core.fields import CheckpointError, GridField, load_field, save_field
from nerfloc_core.render.backend import grid_rgb_sigma_fn
from nerfloc_core.fields.grid import colour_on_rays
from nerfloc_core.fields.nerf_mlp import NeRFMLP


def random_field(resolution=(9, 7, 5), seed=0) -> GridField:
    torch.manual_seed(seed)
    field = GridField([-1.0, -0.5, -0.25], [1.0, 0.5, 0.75], resolution, n_features=4, hidden=16, density_scale=10.0)
    with torch.no_grad():
        field.density.normal_(0.0, 3.0)
        field.features.normal_()
    return field


def points_in_and_around(n=2000, seed=1) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    points = torch.rand(n, 3, generator=generator) * 3.0 - 1.5
    dirs = torch.nn.functional.normalize(torch.randn(n, 3, generator=generator), dim=-1)
    return points, dirs


def test_outputs_are_valid_and_empty_outside_the_box():
    field = random_field()
    points, dirs = points_in_and_around()
    rgb, sigma = field(points, dirs)
    assert rgb.shape == (2000, 3) and sigma.shape == (2000,)
    assert (sigma >= 0).all() and (rgb >= 0).all() and (rgb <= 1).all()
    inside = ((points >= field.bbox_min) & (points <= field.bbox_max)).all(-1)
    assert (sigma[~inside] == 0).all() and (rgb[~inside] == 0).all()
    assert (sigma[inside] > 0).float().mean() > 0.5  # most inside points are occupied with these weights
    assert (rgb[sigma == 0] == 0).all() and (rgb[sigma > 0].sum(-1) > 0).all()


def test_density_at_a_vertex_is_that_vertex_value():
    field = random_field()
    raw = field.density[0, 0, 2, 3, 4].detach()  # (z, y, x) index
    vertex = field.bbox_min + torch.tensor([4.0, 3.0, 2.0]) * field.voxel_size
    expected = field.density_scale * torch.nn.functional.softplus(raw + field.density_shift)
    with torch.no_grad():
        _, sigma = field(vertex[None], torch.tensor([[0.0, 0.0, 1.0]]))
    assert sigma[0].item() == pytest.approx(float(expected) if expected >= field.min_sigma else 0.0, rel=1e-5)


def test_doubling_the_resolution_reproduces_the_field():
    """A trilinear field is trilinear on every half cell, so resampling to 2n-1 vertices is exact."""
    field = random_field()
    fine = field.resampled(field.bbox_min.tolist(), field.bbox_max.tolist(), [2 * r - 1 for r in field.resolution])
    points, dirs = points_in_and_around()
    rgb, sigma = field(points, dirs)
    rgb_fine, sigma_fine = fine(points, dirs)
    torch.testing.assert_close(sigma_fine, sigma, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(rgb_fine, rgb, rtol=1e-4, atol=1e-4)


def test_resampling_to_a_smaller_box_keeps_the_values_inside_it():
    field = random_field((17, 13, 9))
    low, high = [-0.5, -0.25, 0.0], [0.5, 0.25, 0.5]
    small = field.resampled(low, high, [17, 13, 9])  # vertex-aligned, twice as fine: exact
    points, dirs = points_in_and_around(20000)
    inside = ((points >= torch.tensor(low)) & (points <= torch.tensor(high))).all(-1)
    _, sigma = field(points[inside], dirs[inside])
    _, sigma_small = small(points[inside], dirs[inside])
    assert inside.sum() > 100
    torch.testing.assert_close(sigma_small, sigma, rtol=1e-4, atol=1e-4)
    assert (small(points[~inside], dirs[~inside])[1] == 0).all()


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    field = random_field()
    path = save_field(field, tmp_path / "field.pt", {"dataset": "unit", "steps": 3})
    loaded, metadata = load_field(path)
    assert isinstance(loaded, GridField) and loaded.config() == field.config()
    assert metadata == {"dataset": "unit", "steps": 3}
    assert json.loads((tmp_path / "field.json").read_text()) == metadata
    points, dirs = points_in_and_around()
    for a, b in zip(field(points, dirs), loaded(points, dirs)):
        assert torch.equal(a, b)


def test_nerf_pytorch_checkpoints_load_through_load_field(tmp_path):
    torch.manual_seed(0)
    mlp = NeRFMLP()
    path = tmp_path / "200000.tar"
    torch.save({"network_fn_state_dict": mlp.state_dict(), "global_step": 200000}, path)
    loaded, metadata = load_field(path)
    assert isinstance(loaded, NeRFMLP) and metadata["global_step"] == 200000
    points, dirs = points_in_and_around(100)
    for a, b in zip(mlp(points, dirs), loaded(points, dirs)):
        assert torch.equal(a, b)


def test_bad_checkpoint_files_raise_errors_naming_the_file(tmp_path):
    missing = tmp_path / "absent.pt"
    with pytest.raises(CheckpointError, match="absent.pt"):
        load_field(missing)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="garbage.pt"):
        load_field(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="foreign.pt.*not a nerfloc field checkpoint"):
        load_field(foreign)
    truncated = tmp_path / "truncated.pt"
    save_field(random_field(), truncated)
    truncated.write_bytes(truncated.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="truncated.pt"):
        load_field(truncated)
    wrong = tmp_path / "wrong.pt"
    save_field(random_field(), wrong)
    saved = torch.load(wrong, weights_only=True)
    saved["config"]["resolution"] = [4, 4, 4]
    torch.save(saved, wrong)
    with pytest.raises(CheckpointError, match="wrong.pt.*do not fit"):
        load_field(wrong)


def test_the_inference_path_matches_the_differentiable_one():
    """Without grad, the torch backend reads a grid's density and features in one table lookup and
    the colour MLP's direction term once per ray; the field's forward runs grid_sample and the MLP
    on every point. They agree to float rounding (1e-5 on colours in [0, 1], 1e-5 relative on
    densities)."""
    field = random_field(resolution=(9, 7, 5))
    with torch.no_grad():
        for parameter in field.colour_mlp.parameters():
            parameter.normal_(0.0, 0.5)
    points, dirs = points_in_and_around(n=3000)
    rays = torch.arange(3000) // 10  # 10 points a ray, each ray with one direction
    ray_dirs = dirs[::10]
    with torch.enable_grad():
        rgb, sigma = field(points, ray_dirs[rays])
    with torch.no_grad():
        fast_rgb, fast_sigma = grid_rgb_sigma_fn(field)(points, rays, ray_dirs, None)
        plain_rgb, plain_sigma = field(points, ray_dirs[rays])
    assert torch.equal(fast_sigma > 0, sigma > 0) and (sigma > 0).sum() > 150
    assert torch.allclose(fast_sigma, sigma.detach(), rtol=1e-5, atol=1e-6)
    assert (fast_rgb - rgb.detach()).abs().max() < 1e-5
    assert (plain_rgb - rgb.detach()).abs().max() < 1e-5 and torch.allclose(plain_sigma, fast_sigma)


def test_the_colour_mlp_adds_the_direction_term_by_broadcasting_when_rays_have_equal_samples():
    """colour_on_rays with samples_per_ray (no gather of the per-ray term) equals the gathered one."""
    field = random_field(resolution=(9, 7, 5))
    with torch.no_grad():
        for parameter in field.colour_mlp.parameters():
            parameter.normal_(0.0, 0.5)
        features = torch.randn(3000, field.n_features)
        ray_dirs = torch.nn.functional.normalize(torch.randn(300, 3), dim=-1)
        rays = torch.arange(300).repeat_interleave(10)
        first, second, last = field.colour_mlp[0], field.colour_mlp[2], field.colour_mlp[4]
        mlp = (first.weight, first.bias, second.weight, second.bias, last.weight, last.bias, field.view_freqs)
        gathered = colour_on_rays(features, rays, ray_dirs, *mlp)
        broadcast = colour_on_rays(features, rays, ray_dirs, *mlp, samples_per_ray=10)
    assert gathered.shape == broadcast.shape == (3000, 3)
    assert (gathered - broadcast).abs().max() < 1e-6


@pytest.mark.parametrize("case", ["empty file", "keys missing", "config missing its arguments", "config of empty lists"])
def test_malformed_checkpoints_raise_checkpoint_errors_that_say_what_is_wrong(tmp_path, case):
    from nerfloc_core.fields.io import FORMAT

    path = tmp_path / "field.pt"
    whole = {"format": FORMAT, "field_type": "grid", "state_dict": {}, "metadata": {}}
    saved, expected = {
        "empty file": (None, "is empty (0 bytes)"),
        "keys missing": ({"format": FORMAT}, "checkpoint without ['config', 'field_type', 'metadata', 'state_dict']"),
        "config missing its arguments": ({**whole, "config": {}}, "does not make a grid field: TypeError"),
        "config of empty lists": ({**whole, "config": {"bbox_min": [], "bbox_max": [], "resolution": []}},
                                  "does not make a grid field: ValueError"),
    }[case]
    if saved is None:
        path.write_bytes(b"")
    else:
        torch.save(saved, path)
    with pytest.raises(CheckpointError, match="field.pt") as error:
        load_field(path)
    assert expected in str(error.value)
