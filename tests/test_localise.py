import json
import statistics

import numpy as np
import pytest
import torch

from nerfloc_core.datasets import procedural
from nerfloc_core.localise import TrialConfig, run_trial, run_trials_batched
from nerfloc_core.localise.resamplers import PAPER_RESAMPLER, RESAMPLERS
from nerfloc_core.scene import SceneDataset


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """The exact field is elementwise work: on a shared 2-core machine one thread is much faster."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def small_procedural(resolution: int, n_test: int, kind: str = "object") -> SceneDataset:
    """The procedural scene with only its test images rendered (the trial reads training poses only)."""
    camera = procedural.procedural_camera(resolution)
    poses = procedural.camera_poses(100, n_test)
    images = {"train": torch.zeros(0, resolution, resolution, 3),
              "test": procedural.render_views(procedural.ProceduralField(), camera, poses["test"], n_pts=64)}
    return SceneDataset(name="procedural", kind=kind, camera=camera, images=images, poses=poses, source="procedural")


@pytest.fixture(scope="module")
def scene():
    return small_procedural(64, 4)


@pytest.fixture(scope="module")
def field():
    return procedural.ProceduralField()


class CountingField(procedural.ProceduralField):
    calls = 0

    def forward(self, points, view_dirs):
        self.calls += 1
        return super().forward(points, view_dirs)


def comparable(result):
    out = result.to_dict()
    out.pop("wall_seconds")
    return out


def test_pixel_mode_forward_passes_are_exact_and_patch_mode_within_one_percent(scene, field):
    base = TrialConfig(dataset="procedural", sampler="rand", n_poses=10, n_pixels=100, n_pts=8, iterations=3)
    pixel = run_trial(base, field, scene)
    assert pixel.forward_passes == 10 * 100 * 8 * 3
    assert [r.cumulative_forward_passes for r in pixel.iterations] == [8000, 16000, 24000]
    assert pixel.n_pixels_rendered == 100 and len(pixel.pixels) == 100
    patch = run_trial(base.model_copy(update={"mode": "patch"}), field, scene)
    assert patch.n_pixels_rendered == 99  # 11 centres x 9
    assert abs(patch.forward_passes - pixel.forward_passes) <= 0.01 * pixel.forward_passes
    pixels = np.array(patch.pixels).reshape(11, 9, 2)
    np.testing.assert_array_equal(pixels - pixels[:, 4:5], np.broadcast_to(
        np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(9, 2), (11, 9, 2)))


def test_same_config_and_seed_give_identical_results(scene, field):
    config = TrialConfig(dataset="procedural", sampler="MSERrand", n_poses=10, n_pixels=50, n_pts=8, iterations=4,
                         seed=7)
    first, second = run_trial(config, field, scene), run_trial(config, field, scene)
    assert comparable(first) == comparable(second)
    other = run_trial(config.model_copy(update={"seed": 8}), field, scene)
    assert other.top_poses != first.top_poses
    json.dumps(first.to_dict())  # plain data


def random_grid_field():
    from nerfloc_core.fields.grid import GridField

    torch.manual_seed(0)
    grid = GridField([-1.5, -1.5, -0.2], [1.5, 1.5, 1.6], (32, 32, 24))
    with torch.no_grad():
        for parameter in grid.parameters():
            parameter.add_(0.5 * torch.randn_like(parameter))
    return grid


def test_batched_equals_unbatched_with_a_grid_field(scene):
    grid = random_grid_field()
    configs = [TrialConfig(dataset="procedural", sampler=sampler, n_poses=8, n_pixels=60, n_pts=8, iterations=3,
                           seed=seed) for seed, sampler in enumerate(["rand", "MSERrand", "ORB", "randfix"])]
    alone = [run_trial(config, grid, scene) for config in configs]
    batched = run_trials_batched(configs, grid, scene, max_points_per_call=2 * 8 * 60 * 8)
    assert [comparable(b) for b in batched] == [comparable(a) for a in alone]


def test_batched_equals_unbatched_per_trial(scene, field):
    configs = [TrialConfig(dataset="procedural", sampler=sampler, mode=mode, n_poses=8, n_pixels=45, n_pts=n_pts,
                           iterations=3, seed=seed)
               for sampler, mode, n_pts, seed in [("rand", "pixel", 8, 0), ("MSERrand", "patch", 8, 1),
                                                  ("ORB", "pixel", 12, 2), ("randfix", "pixel", 8, 3),
                                                  ("MSER", "patch", 12, 0)]]
    alone = [run_trial(config, field, scene) for config in configs]
    counting = CountingField()
    # room for about two trials per call: several groups, and n_pts 8 and 12 never share one
    batched = run_trials_batched(configs, counting, scene, max_points_per_call=2 * 8 * 45 * 12)
    assert [comparable(b) for b in batched] == [comparable(a) for a in alone]
    assert counting.calls < sum(len(a.iterations) for a in alone)


def test_bad_settings_fail_before_rendering(scene):
    never = CountingField()
    bad = [(dict(sampler="MSERand"), "did you mean 'MSERrand'"),
           (dict(n_pixels=0), "n_pixels\n  Input should be greater than 0"),
           (dict(n_poses=4), "n_poses \\(4\\) must be at least n_top \\(5\\)"), (dict(query_view=4), "outside the test"),
           (dict(mode="patches"), "mode\n  Input should be 'pixel' or 'patch'"),
           (dict(mode="patch", n_pixels=5), "at least 9")]
    for change, message in bad:
        with pytest.raises(ValueError, match=message):
            run_trial(TrialConfig(dataset="procedural", **change), never, scene)
        with pytest.raises(ValueError, match=message):
            run_trials_batched([TrialConfig(dataset="procedural"), TrialConfig(dataset="procedural", **change)],
                               never, scene)
    assert never.calls == 0


def test_query_view_from_the_seed(scene, field):
    views = {run_trial(TrialConfig(dataset="procedural", sampler="rand", n_poses=5, n_pixels=10, n_pts=4,
                                   iterations=1, seed=seed), field, scene).query_view for seed in range(8)}
    assert len(views) > 1 and views <= set(range(4))


def test_rand_and_mserrand_converge_on_the_exact_field(scene, field):
    """A smaller version of the convergence check (full size: benchmarks/bench_localise.py)."""
    for sampler in ("rand", "MSERrand"):
        results = [run_trial(TrialConfig(dataset="procedural", sampler=sampler, n_poses=40, n_pixels=200, n_pts=16,
                                         iterations=10, seed=seed), field, scene) for seed in range(3)]
        assert statistics.median(r.error_pct for r in results) < 3.0, [r.error_pct for r in results]
        for r in results:
            assert r.iterations[0].error_pct > r.error_pct
            assert r.forward_passes_to_10pct is not None and r.forward_passes_to_10pct <= r.forward_passes


def test_forward_facing_scenes_use_pick_and_perturb(field):
    scene = small_procedural(48, 2, kind="forward")
    config = TrialConfig(dataset="procedural", sampler="randfix", n_poses=30, n_pixels=100, n_pts=16, iterations=8,
                         init_rotation_deg=3.0, init_translation=0.1, query_view=0)
    result = run_trial(config, field, scene)
    kept = [np.array(p) for p in result.top_poses]
    assert all(np.allclose(p[:3, :3] @ p[:3, :3].T, np.eye(3), atol=1e-5) for p in kept)
    assert result.error_pct < result.iterations[0].error_pct
    # the best third is kept and re-rendered at the same (fixed) pixels: the best weight never drops
    best = [r.best_weight for r in result.iterations]
    assert all(later >= earlier for earlier, later in zip(best, best[1:])) and best[-1] > best[0]


def test_command_line_writes_json_and_figure(scene, tmp_path, monkeypatch, capsys):
    from nerfloc_core.cli import localise as localise_cli

    monkeypatch.setattr("nerfloc_core.datasets.load_dataset", lambda *args, **kwargs: scene)
    out = tmp_path / "trial.json"
    localise_cli.main(["--dataset", "procedural", "--field", "procedural", "--sampler", "MSERrand", "--poses", "10",
                   "--pixels", "50", "--pts", "8", "--iterations", "3", "--seed", "1", "--json", str(out),
                   "--figure", str(tmp_path / "trial.png")])
    saved = json.loads(out.read_text())
    assert saved["config"]["sampler"] == "MSERrand" and saved["forward_passes"] == 10 * 50 * 8 * 3
    assert len(saved["iterations"]) == 3 and len(saved["top_poses"]) == 5
    assert "error" in capsys.readouterr().out
    assert (tmp_path / "trial.png").stat().st_size > 10_000
    with pytest.raises(SystemExit, match="did you mean 'ORBrand'"):
        localise_cli.main(["--dataset", "procedural", "--field", "procedural", "--sampler", "ORBrnd"])


@pytest.mark.parametrize("switch", [{"resampling": "weighted"}, {"error_metric": "mse"},
                                    {"error_metric": "ssim", "mode": "patch"},
                                    {"orb_detector": "opencv", "sampler": "ORB"}, {"cem_min_std_deg": 30.0}])
def test_each_ambiguity_switch_reaches_algorithm_1(scene, field, switch):
    if "orb_detector" in switch:  # OpenCV's defaults find no ORB keypoint 31 pixels or less from the border
        scene = small_procedural(128, 2)
    base = TrialConfig(dataset="procedural", sampler=switch.get("sampler", "rand"), n_poses=10, n_pixels=64, n_pts=8,
                       iterations=4, seed=1)
    default, switched = run_trial(base, field, scene), run_trial(base.model_copy(update=switch), field, scene)
    assert default.top_poses != switched.top_poses or default.pixels != switched.pixels
    assert switched.config.__dict__ | switch == switched.config.__dict__


@pytest.mark.parametrize(("setting", "value"), [("resampling", "proportional"), ("error_metric", "l2"),
                                                ("orb_detector", "fast"), ("cem_min_std_deg", -1.0)])
def test_bad_switch_values_are_refused_naming_the_setting(setting, value):
    with pytest.raises(ValueError, match=setting):
        TrialConfig(dataset="procedural", **{setting: value})


def test_the_ssim_error_is_for_patch_mode_only_and_localises_there(scene, field):
    with pytest.raises(ValueError, match="error_metric 'ssim' compares 3x3 patches: it needs mode 'patch'"):
        TrialConfig(dataset="procedural", error_metric="ssim")
    results = [run_trial(TrialConfig(dataset="procedural", sampler="MSERrand", mode="patch", n_poses=40, n_pixels=198,
                                     n_pts=16, iterations=10, seed=seed, error_metric="ssim"), field, scene)
               for seed in range(3)]
    assert statistics.median(r.error_pct for r in results) < 5.0, [r.error_pct for r in results]


def test_weights_that_underflow_still_rank_the_particles(scene, field):
    """Squared errors on 8-bit colours make exp(-e / sigma_e) underflow to 0 for every particle;
    Algorithm 1 ranks by the weights relative to the best, so the MSE reading still localises."""
    config = TrialConfig(dataset="procedural", sampler="rand", n_poses=30, n_pixels=200, n_pts=16, iterations=8,
                         seed=2, error_metric="mse")
    result = run_trial(config, field, scene)
    assert result.iterations[0].best_weight == 0.0  # every absolute weight underflowed
    assert result.error_pct < 0.5 * result.iterations[0].error_pct


def test_the_paper_resampler_is_the_default_and_changes_nothing(scene, field):
    base = TrialConfig(dataset="procedural", sampler="rand", n_poses=12, n_pixels=50, n_pts=8, iterations=4, seed=3)
    assert comparable(run_trial(base.model_copy(update={"resampler": "paper"}), field, scene))["top_poses"] == \
        comparable(run_trial(base, field, scene))["top_poses"]


@pytest.mark.parametrize("resampler", [name for name in RESAMPLERS if name != PAPER_RESAMPLER])
def test_the_resamplers_beyond_the_paper_localise_an_object_scene(scene, field, resampler):
    results = [run_trial(TrialConfig(dataset="procedural", sampler="MSERrand", n_poses=40, n_pixels=200, n_pts=16,
                                     iterations=10, seed=seed, resampler=resampler), field, scene) for seed in range(3)]
    assert statistics.median(r.error_pct for r in results) < 5.0, [r.error_pct for r in results]
    assert all(r.error_pct < r.iterations[0].error_pct for r in results)


def test_mcl_localises_a_forward_facing_scene_and_smoothed_cem_is_refused_there(field):
    scene = small_procedural(48, 2, kind="forward")
    config = TrialConfig(dataset="procedural", sampler="rand", n_poses=30, n_pixels=100, n_pts=16, iterations=8,
                         init_rotation_deg=3.0, init_translation=0.1, query_view=0, resampler="mcl",
                         mcl_rotation_deg=1.0, mcl_translation=0.03)
    result = run_trial(config, field, scene)
    assert result.error_pct < 0.5 * result.iterations[0].error_pct
    assert all(np.allclose(np.array(p)[:3, :3] @ np.array(p)[:3, :3].T, np.eye(3), atol=1e-5) for p in result.top_poses)
    with pytest.raises(ValueError, match=r"'cem_smoothed' works on object scenes only; .* \(use 'paper' or 'mcl'\)"):
        run_trial(config.model_copy(update={"resampler": "cem_smoothed"}), field, scene)


@pytest.mark.parametrize(("setting", "value"), [("resampler", "pf"), ("cem_smoothing", 0.0), ("mcl_anneal", 1.5),
                                                ("mcl_rotation_deg", -1.0)])
def test_bad_resampler_settings_are_refused_naming_them(setting, value):
    with pytest.raises(ValueError, match=setting):
        TrialConfig(dataset="procedural", **{setting: value})


def test_replicates_cover_every_view_before_repeating_one(scene):
    from nerfloc_core.localise import resolve_query_view

    n_views = scene.split("test")[0].shape[0]
    views = [resolve_query_view(TrialConfig(dataset="procedural", replicate=r), scene) for r in range(3 * n_views)]
    for start in range(0, len(views), n_views):
        assert sorted(views[start:start + n_views]) == list(range(n_views))  # each round uses every view once
    assert resolve_query_view(TrialConfig(dataset="procedural", replicate=1, query_view=0), scene) == 0  # stated wins


def test_each_replicate_is_its_own_start_shared_by_its_samplers_and_modes(scene, field):
    from nerfloc_core.localise import particle_search, trial_generators

    def start(**settings):
        config = TrialConfig(dataset="procedural", n_poses=8, **settings)
        return particle_search(config, scene).initial(trial_generators(config)[2])

    legacy = start(seed=0)
    assert np.array_equal(start(seed=0), legacy)  # reproducible
    replicates = [start(seed=0, replicate=r) for r in range(3)]
    assert all(not np.allclose(r, legacy) for r in replicates)  # not the seed's own start
    assert not np.allclose(replicates[0], replicates[1]) and not np.allclose(replicates[1], replicates[2])
    assert np.array_equal(start(seed=0, replicate=1, sampler="ORB", mode="patch"), replicates[1])  # paired
    a = run_trial(TrialConfig(dataset="procedural", sampler="rand", n_poses=8, n_pixels=50, n_pts=8, iterations=2,
                              replicate=1), field, scene)
    b = run_trial(TrialConfig(dataset="procedural", sampler="rand", n_poses=8, n_pixels=50, n_pts=8, iterations=2,
                              replicate=1), field, scene)
    assert comparable(a) == comparable(b) and a.query_view == 1 % scene.split("test")[0].shape[0]


@pytest.mark.parametrize(("setting", "value"), [("replicate", -1), ("seed", -1), ("seed", 2**32)])
def test_seeds_and_replicates_out_of_range_are_refused(setting, value):
    with pytest.raises(ValueError, match=setting):
        TrialConfig(dataset="procedural", **{setting: value})


def test_the_command_line_refuses_a_checkpoint_with_nan_weights(scene, tmp_path, monkeypatch):
    from nerfloc_core.cli import localise as localise_cli
    from nerfloc_core.fields import GridField, save_field

    field = GridField([-1.0] * 3, [1.0] * 3, [8] * 3, n_features=4, hidden=8)
    with torch.no_grad():
        field.features.fill_(float("nan"))
    save_field(field, tmp_path / "nan.pt", {"dataset": "procedural"})
    monkeypatch.setattr("nerfloc_core.datasets.load_dataset", lambda *args, **kwargs: scene)
    with pytest.raises(SystemExit, match="non-finite \\(NaN or inf\\) weights in"):
        localise_cli.main(["--dataset", "procedural", "--checkpoint", str(tmp_path / "nan.pt"), "--poses", "10",
                           "--pixels", "20", "--pts", "4", "--iterations", "2"])
