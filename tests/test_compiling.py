"""The compiled CPU kernels: the policy (auto after enough rows, always, never), the fallback to
eager code where compiling fails, and renders and trial outcomes equal to the eager kernels'."""

from __future__ import annotations

import warnings

import pytest
import torch

from nerfloc_core.render import compiling
from nerfloc_core.render.compiling import compiled_when_it_pays
from nerfloc_core.localise import TrialConfig, run_trial
from nerfloc_core.render.renderer import render_pixels
from nerfloc_core.render.rays import image_pixels
from nerfloc_core.fields.grid import density_and_features
from tests.test_occupancy import COLOUR_TOLERANCE, scene, without_skipping  # noqa: F401 (scene: the fixture)


def doubled(x: torch.Tensor, offset: float) -> torch.Tensor:
    return 2.0 * x + offset


@pytest.fixture
def fake_compile(monkeypatch):
    """torch.compile replaced by a wrapper that counts the calls of what it 'compiled'."""
    calls = []

    def compile_(function, dynamic):
        def compiled(*args):
            calls.append(args[0].shape[0])
            return function(*args)
        return compiled

    monkeypatch.setattr(torch, "compile", compile_)
    return calls


def test_an_unknown_policy_is_an_error_naming_the_variable(monkeypatch):
    monkeypatch.setenv("NERFLOC_COMPILE", "sometimes")
    with pytest.raises(ValueError, match=r"\$NERFLOC_COMPILE must be one of auto, always, never, got 'sometimes'"):
        compiling.compile_policy()


def test_auto_compiles_once_the_kernel_has_seen_enough_rows(monkeypatch, fake_compile):
    monkeypatch.setenv("NERFLOC_COMPILE", "auto")
    monkeypatch.setattr(compiling, "COMPILE_AFTER_ROWS", 25)
    kernel = compiled_when_it_pays(doubled)
    x = torch.arange(10.0)
    with torch.no_grad():
        results = [kernel(x, 1.0) for _ in range(4)]
    assert fake_compile == [10, 10]  # rows 10 and 20 eager; 30 and 40 compiled
    assert all(torch.equal(r, 2.0 * x + 1.0) for r in results)


def test_never_gradients_tiny_inputs_and_the_gpu_stay_eager(monkeypatch, fake_compile):
    kernel = compiled_when_it_pays(doubled)
    monkeypatch.setenv("NERFLOC_COMPILE", "never")
    with torch.no_grad():
        kernel(torch.ones(5), 0.0)
    monkeypatch.setenv("NERFLOC_COMPILE", "always")
    kernel(torch.ones(5, requires_grad=True), 0.0)  # gradients on
    with torch.no_grad():
        kernel(torch.ones(1), 0.0)
    assert fake_compile == []
    with torch.no_grad():
        kernel(torch.ones(5), 0.0)
    assert fake_compile == [5]


def test_a_failed_compile_warns_once_and_runs_eagerly(monkeypatch):
    def broken(function, dynamic):
        def compiled(*args):
            raise RuntimeError("InvalidCxxCompiler: no working C++ compiler found")
        return compiled

    monkeypatch.setattr(torch, "compile", broken)
    monkeypatch.setenv("NERFLOC_COMPILE", "always")
    kernel = compiled_when_it_pays(doubled)
    x = torch.arange(6.0)
    with torch.no_grad():
        with pytest.warns(RuntimeWarning, match="doubled: torch.compile failed, running eagerly .*no working C"):
            first = kernel(x, 0.5)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            second = kernel(x, 0.5)  # eager now, without a second warning
    assert torch.equal(first, 2.0 * x + 0.5) and torch.equal(second, first)
    assert kernel.state["failed"]


@pytest.mark.slow
@pytest.mark.parametrize("skipping", [True, False], ids=["skipping", "dense"])
def test_compiled_kernels_render_and_localise_as_the_eager_ones(scene, skipping, monkeypatch):
    """The real torch.compile (inductor's C++): colours within COLOUR_TOLERANCE (measured: equal)
    and the same trial outcomes, with empty-space skipping and without (the dense path, where
    every ray's samples go to the field together)."""
    dataset, field = scene
    monkeypatch.setenv("NERFLOC_NATIVE", "off")  # the torch path, whose kernels these are
    if not skipping:
        without_skipping(monkeypatch)
    poses, pixels = dataset.poses["train"][:6], image_pixels(dataset.camera)[::7]
    config = TrialConfig(dataset=dataset.name, sampler="MSERrand", mode="pixel", n_poses=12, n_pixels=90, n_pts=16,
                         iterations=6, seed=1)
    runs = {}
    for policy in ("never", "always"):
        monkeypatch.setenv("NERFLOC_COMPILE", policy)
        with torch.no_grad():
            runs[policy] = render_pixels(field, dataset.camera, poses, pixels, n_pts=32), run_trial(config, field, dataset)
    (eager_render, eager_trial), (compiled_render, compiled_trial) = runs["never"], runs["always"]
    assert (compiled_render.rgb - eager_render.rgb).abs().max() <= COLOUR_TOLERANCE
    assert compiled_render.points_evaluated == eager_render.points_evaluated
    assert compiled_trial.error_pct == pytest.approx(eager_trial.error_pct, abs=1e-6)
    assert compiled_trial.pixels == eager_trial.pixels
    assert density_and_features.state["compiled"] is not None and not density_and_features.state["failed"]
