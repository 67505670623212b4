"""Training: determinism for a seed, resume after a kill, and a short run on lego with a PSNR floor."""

from __future__ import annotations

import json

import pytest
import torch

import nerfloc_core.train.training as train
from nerfloc_core.datasets import load_dataset
from nerfloc_core.datasets.procedural import load_procedural
from nerfloc_core.fields import load_field
from nerfloc_core.train import TrainConfig, train_field

QUICK = dict(batch_rays=512, resolutions=(24, 32), stage_starts=(0.0, 0.5), eval_every_s=1e9, eval_pts=(16,),
             checkpoint_every_s=1e9)
# The short lego run below measured 20.08 dB (marched) and 20.04 dB (renderer, N_pts 64) on 3 test views
# (colour MLP width 32; 19.97 and 19.93 dB with width 64).
FLOOR_MARCHED, FLOOR_64 = 18.0, 18.0


@pytest.fixture(scope="module")
def small_scene():
    return load_procedural(resolution=32, n_train=12, n_test=2)


def trained_state(out_dir) -> dict:
    field, metadata = load_field(out_dir / "field.pt")
    return {"state": field.state_dict(), "config": field.config(), "steps": metadata["steps"]}


def assert_same_state(a: dict, b: dict) -> None:
    assert a["config"] == b["config"] and a["steps"] == b["steps"]
    for name in a["state"]:
        assert torch.equal(a["state"][name], b["state"][name]), name


def test_same_seed_gives_the_same_checkpoint(small_scene, tmp_path):
    config = TrainConfig(steps=8, seed=3, **QUICK)
    reports = []
    runs = [trained_state(train_field(small_scene, config, tmp_path / f"run{i}", False, reports.append).out_dir)
            for i in range(2)]
    assert_same_state(*runs)
    assert [(r.step, r.fraction) for r in reports[:8]] == [(step, step / 8) for step in range(1, 9)]
    training = [r for r in reports if not r.evaluated]
    assert all(r.test_psnr is None and r.batch_psnr > 0 for r in training)  # no curve point at eval_every_s 1e9
    evaluated = [r.evaluated for r in reports if r.evaluated]  # the final evaluation's, after each view
    assert evaluated.count("test view 1 of 2") == 2 and set(evaluated) <= {"test view 1 of 2", "test view 2 of 2"}
    other = trained_state(train_field(small_scene, TrainConfig(steps=8, seed=4, **QUICK), tmp_path / "other",
                                      False).out_dir)
    assert not torch.equal(other["state"]["features"], runs[0]["state"]["features"])


def test_a_killed_run_resumes_where_it_stopped(small_scene, tmp_path, monkeypatch):
    config = TrainConfig(steps=8, seed=0, **(QUICK | {"checkpoint_every_s": 0.0}))
    reference = trained_state(train_field(small_scene, config, tmp_path / "whole", False).out_dir)

    real_step, calls = train.train_step, []

    def dying_step(state, *args):
        if len(calls) == 5:
            raise KeyboardInterrupt
        calls.append(state.step)
        return real_step(state, *args)

    monkeypatch.setattr(train, "train_step", dying_step)
    with pytest.raises(KeyboardInterrupt):
        train_field(small_scene, config, tmp_path / "killed", False)
    assert not (tmp_path / "killed" / "field.pt").exists()
    monkeypatch.setattr(train, "train_step", real_step)
    resumed_steps = []
    monkeypatch.setattr(train, "train_step", lambda state, *args: resumed_steps.append(state.step) or
                        real_step(state, *args))
    train_field(small_scene, config, tmp_path / "killed", False)
    assert resumed_steps == [5, 6, 7]  # continued after the 5 saved steps
    assert_same_state(trained_state(tmp_path / "killed"), reference)


def test_a_changed_config_does_not_resume_silently(small_scene, tmp_path):
    train_field(small_scene, TrainConfig(steps=2, **QUICK), tmp_path, False)
    with pytest.raises(ValueError, match="different TrainConfig"):
        train_field(small_scene, TrainConfig(steps=3, **QUICK), tmp_path, False)


# The TrainConfig fern's reproduction field was saved with (models/fern-0752276daa73085a/train_state.pt and
# field.json, written when TrainConfig was a dataclass), and the grid settings it came from.
FERN_SAVED = {"steps": 0, "minutes": 10, "clock": "wall", "seed": 0, "batch_rays": 4096, "resolutions": [64, 96, 128],
              "stage_starts": [0.0, 0.2, 0.5], "n_features": 12, "hidden": 32, "object_bound": 1.5,
              "shrink_margin": 0.05, "occupied_alpha": 0.001, "carve_background": True, "step_voxels": 1.0,
              "weight_threshold": 0.0001, "lr_grid": 0.1, "lr_mlp": 0.001, "lr_final_factor": 0.1, "eval_every_s": 60.0,
              "curve_views": 5, "eval_pts": [16, 32, 64], "test_views": 10, "checkpoint_every_s": 60.0}
FERN_SETTINGS = {"minutes": 10, "test_views": 10, "batch_rays": 4096, "step_voxels": 1.0, "resolutions": [64, 96, 128],
                 "stage_starts": [0.0, 0.2, 0.5]}


def test_a_run_saved_before_still_resumes_with_the_same_settings():
    """TrainState.load compares the saved config with the run's as JSON values."""
    assert train.as_json(train.training_settings(TrainConfig(**FERN_SETTINGS).model_dump())) == FERN_SAVED


@pytest.mark.parametrize(("settings", "fault"), [({"clock": "gpu"}, "clock"), ({"resolutions": (32,)}, "same length"),
                                                 ({"minutes": 0}, "set steps > 0 or minutes > 0"),
                                                 ({"batch_ray": 512}, "batch_ray")])
def test_bad_settings_are_refused_naming_them(settings, fault):
    with pytest.raises(ValueError, match=fault):
        TrainConfig(**settings)


def test_the_cli_takes_every_knob_as_a_flag_and_switches_booleans_off():
    from nerfloc_core.cli.train import parse_args

    base = ["--dataset", "lego", "--out", "out"]
    _, config = parse_args(base + ["--no-carve-background", "--resolutions", "32", "48", "--stage-starts", "0", "0.5",
                                   "--minutes", "2"])
    assert config.carve_background is False and config.resolutions == (32, 48) and config.minutes == 2.0
    assert parse_args(base)[1] == TrainConfig()


@pytest.mark.slow
def test_a_short_lego_run_beats_its_psnr_floor(data_root, tmp_path):
    lego = load_dataset("lego", "blender", data_root)
    config = TrainConfig(steps=60, batch_rays=4096, resolutions=(64,), stage_starts=(0.0,), lr_final_factor=1.0,
                         eval_every_s=1e9, eval_pts=(64,), test_views=3, eval_fraction=0.0)
    summary = train_field(lego, config, tmp_path, False)
    metadata = json.loads((tmp_path / "field.json").read_text())
    assert metadata["steps"] == 60 and metadata["dataset"] == "lego" and metadata["test_views"] == 3
    assert metadata["field_config"] == summary.metadata["field_config"]
    psnr = metadata["test_psnr"]
    assert psnr["marched_0.5_voxels"] > FLOOR_MARCHED and psnr["n_pts_64"] > FLOOR_64
    assert (tmp_path / "curve.png").stat().st_size > 1000


@pytest.mark.parametrize("forward", [False, True], ids=["object-white-background", "forward-ndc"])
def test_marched_render_converges_to_the_renderers(forward):
    """Training's marcher and the renderer are one quadrature: with fine steps they agree, including
    what a ray sees past every sample (white in object scenes, the field at the far plane in NDC)."""
    from nerfloc_core.fields.grid import GridField
    from nerfloc_core.render.rays import image_pixels, pixel_rays
    from nerfloc_core.render.renderer import render_rays

    dataset = load_procedural(resolution=24, n_train=4, n_test=1, forward=forward)
    rays = train.camera_rays(dataset.camera, dataset.split("test")[1][:1])
    config = TrainConfig(steps=1)
    box_min, box_max = train.initial_box(dataset, rays, config)
    torch.manual_seed(0)
    field = GridField(box_min, box_max, [12, 11, 10], n_features=4, hidden=8, density_scale=1.0)
    with torch.no_grad():
        field.density.normal_(-1.0, 1.0)  # patchy, thin: much light is left after the last sample
        field.features.normal_()
    with torch.no_grad():
        marched = train.render_marched(field, dataset.camera, rays, step_voxels=0.02, weight_threshold=0.0)
        origins, directions = pixel_rays(dataset.camera, dataset.split("test")[1][:1], image_pixels(dataset.camera))
        uniform = render_rays(field, dataset.camera, origins.reshape(-1, 3), directions.reshape(-1, 3), 4096).rgb
        uniform_depths = torch.linspace(dataset.camera.near, dataset.camera.far, 4096)
        points = rays.origins[:, None] + uniform_depths[None, :, None] * rays.directions[:, None]
        _, sigma = field(points.reshape(-1, 3), rays.view_dirs.repeat_interleave(4096, 0))
        spacing = (uniform_depths[1] - uniform_depths[0]) * rays.directions.norm(dim=-1)
        left_after_samples = torch.exp(-(sigma.reshape(-1, 4096)[:, :-1].sum(-1) * spacing))
    assert left_after_samples.mean() > 0.2  # so the last sample matters
    assert train.psnr(marched, uniform) > 35.0
