"""The native grid-field renderer (nerfloc_core/native): renders and trial outcomes equal to the
torch path's, its build cache, and the torch path wherever it does not run (no compiler, sizes
beyond its own, NERFLOC_NATIVE=off, gradients)."""

from __future__ import annotations

import pytest
import torch

from nerfloc_core import native
from nerfloc_core.fields.grid import GridField
from nerfloc_core.localise import TrialConfig, run_trial
from nerfloc_core.native import grid_render
from nerfloc_core.rays import image_pixels
from nerfloc_core.renderer import render_chunk, render_pixels
from tests.test_occupancy import COLOUR_TOLERANCE, scene, without_skipping  # noqa: F401 (scene: the fixture)

pytestmark = pytest.mark.skipif(grid_render.kernel() is None, reason="the native kernel is off or cannot be built here: the torch path runs")


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread, as trials run: with two, MKL's products (the per-ray direction terms)
    can round differently from run to run, which these random fields amplify to 1e-4."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def torch_path(monkeypatch):
    monkeypatch.setattr(GridField, "rendered", lambda self, *args: None)


def random_field(n_features=12, hidden=32, resolution=(9, 7, 11), seed=0) -> GridField:
    """A GridField with random grids and MLP: densities around min_sigma, so that some samples
    are empty and some opaque."""
    generator = torch.Generator().manual_seed(seed)
    field = GridField([-1.0, -0.8, -1.2], [1.1, 0.9, 1.0], resolution, n_features=n_features, hidden=hidden)
    with torch.no_grad():
        field.density.copy_(torch.randn(field.density.shape, generator=generator) * 3.0 - 4.0)
        field.features.copy_(torch.randn(field.features.shape, generator=generator))
        for layer in (field.colour_mlp[0], field.colour_mlp[2], field.colour_mlp[4]):
            layer.weight.copy_(torch.randn(layer.weight.shape, generator=generator) * 0.5)
            layer.bias.copy_(torch.randn(layer.bias.shape, generator=generator) * 0.1)
    return field


def random_rays(n_rays, n_pts, seed=1):
    """origins, directions (n_rays, 3) through the field's box, view directions, depths (n_rays, n_pts)."""
    generator = torch.Generator().manual_seed(seed)
    origins = torch.randn(n_rays, 3, generator=generator) * 0.3 - torch.tensor([0.0, 0.0, 2.0])
    directions = torch.randn(n_rays, 3, generator=generator) * 0.3 + torch.tensor([0.0, 0.0, 1.0])
    depths = torch.linspace(1.0, 3.5, n_pts).expand(n_rays, n_pts).contiguous()
    return origins, directions, directions / directions.norm(dim=-1, keepdim=True), depths


@pytest.mark.parametrize("n_pts", [16, 24, 7])
@pytest.mark.parametrize("white_background", [True, False])
def test_native_rays_match_the_torch_path(n_pts, white_background):
    field = random_field()
    origins, directions, view_dirs, depths = random_rays(300, n_pts)
    with torch.no_grad():
        colours, evaluated = field.rendered(origins, directions, view_dirs, depths, white_background)
        field.rendered = lambda *args: None  # this instance only: the torch path
        expected, expected_evaluated = render_chunk(field, origins, directions, view_dirs, depths, white_background,
                                                    field.occupancy_grid())
    assert (colours - expected).abs().max() <= COLOUR_TOLERANCE
    assert colours.std() > 0.05  # (a render with structure, not a background)
    assert evaluated.sum() == pytest.approx(int(expected_evaluated.sum()), rel=1e-3)


@pytest.mark.parametrize("skipping", [True, False], ids=["skipping", "dense"])
def test_native_renders_and_localises_as_the_torch_path(scene, skipping, monkeypatch):
    """Procedural scenes baked into grid fields: colours within COLOUR_TOLERANCE, the same
    evaluated samples (to 0.1 %: the torch path's ray-box test rounds otherwise), the same trial."""
    dataset, field = scene
    if not skipping:
        without_skipping(monkeypatch)
    poses, pixels = dataset.poses["train"][:6], image_pixels(dataset.camera)[::7]
    config = TrialConfig(dataset=dataset.name, sampler="MSERrand", mode="pixel", n_poses=12, n_pixels=90, n_pts=16,
                         iterations=6, seed=1)
    with torch.no_grad():
        fused = render_pixels(field, dataset.camera, poses, pixels, n_pts=32), run_trial(config, field, dataset)
        torch_path(monkeypatch)
        reference = render_pixels(field, dataset.camera, poses, pixels, n_pts=32), run_trial(config, field, dataset)
    (fused_render, fused_trial), (torch_render, torch_trial) = fused, reference
    assert (fused_render.rgb - torch_render.rgb).abs().max() <= COLOUR_TOLERANCE
    assert fused_render.points_evaluated == pytest.approx(torch_render.points_evaluated, rel=1e-3)
    if not skipping:
        assert fused_render.points_evaluated == fused_render.points_queried
    assert fused_trial.error_pct == pytest.approx(torch_trial.error_pct, abs=1e-6)
    assert fused_trial.pixels == torch_trial.pixels


def test_fields_beyond_the_kernels_sizes_take_the_torch_path():
    origins, directions, view_dirs, depths = random_rays(50, 16)
    with torch.no_grad():
        assert random_field(hidden=30).rendered(origins, directions, view_dirs, depths, True) is None  # not a multiple of 4
        assert random_field(n_features=16).rendered(origins, directions, view_dirs, depths, True) is None  # 17 > 16
        assert random_field(n_features=5, hidden=8).rendered(origins, directions, view_dirs, depths, True) is not None


def test_gradients_and_the_setting_turn_it_off(monkeypatch):
    field = random_field()
    rays = random_rays(20, 16)
    assert field.rendered(*rays, True) is None  # gradients on: training renders through autograd
    with torch.no_grad():
        monkeypatch.setenv("NERFLOC_NATIVE", "off")
        assert field.rendered(*rays, True) is None
        monkeypatch.setenv("NERFLOC_NATIVE", "on")
        assert field.rendered(*rays, True) is not None
        monkeypatch.setenv("NERFLOC_NATIVE", "maybe")
        with pytest.raises(ValueError, match=r"\$NERFLOC_NATIVE must be on or off, got 'maybe'"):
            field.rendered(*rays, True)


def test_without_a_compiler_it_warns_once_and_the_torch_path_renders(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path / "cache"))
    native.library.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="native kernel grid_render: no C compiler .*no-such-compiler"):
            assert grid_render.kernel() is None
        field = random_field()
        origins, directions, view_dirs, depths = random_rays(40, 16)
        with torch.no_grad():
            assert field.rendered(origins, directions, view_dirs, depths, True) is None  # no second warning
    finally:
        native.library.cache_clear()


def test_a_compile_error_says_what_the_compiler_said(monkeypatch, tmp_path):
    source = tmp_path / "broken.c"
    source.write_text("int f(void) { return undefined_name; }\n")
    monkeypatch.setattr(native, "SOURCE_DIR", tmp_path)
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path / "cache"))
    with pytest.raises(RuntimeError, match="(?s)failed on broken.c: .*undefined_name"):
        native.build("broken")
    assert list((tmp_path / "cache").iterdir()) == []  # nothing half-written left behind


def test_builds_are_cached_by_source(monkeypatch, tmp_path):
    monkeypatch.setattr(native, "SOURCE_DIR", tmp_path)
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path / "cache"))
    (tmp_path / "k.c").write_text("int k(void) { return 1; }\n")
    first = native.build("k")
    stamp = first.stat().st_mtime_ns
    assert native.build("k") == first and first.stat().st_mtime_ns == stamp  # not rebuilt
    (tmp_path / "k.c").write_text("int k(void) { return 2; }\n")
    second = native.build("k")
    assert second != first and second.exists()


def test_a_point_that_is_not_a_number_is_no_hit_and_no_crash():
    field = random_field()
    origins, directions, view_dirs, depths = random_rays(4, 16)
    origins[1] = float("nan")
    directions[2, 0] = float("inf")
    with torch.no_grad():
        colours, evaluated = field.rendered(origins, directions, view_dirs, depths, True)
    assert torch.equal(colours[1], torch.ones(3))  # nothing hit: the white background
    assert torch.isfinite(colours).all()


def test_a_double_precision_field_takes_the_torch_path():
    field = random_field().double()
    origins, directions, view_dirs, depths = (t.double() for t in random_rays(10, 16))
    with torch.no_grad():
        assert field.rendered(origins, directions, view_dirs, depths, True) is None
