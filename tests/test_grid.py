"""Grid files: validation (malformed grids name their fault), expansion, stable ids, dry run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from orchestrator.grid import GridError, expand, load_grid

REPO = Path(__file__).resolve().parents[1]
GOOD = {
    "name": "good",
    "datasets": [{"name": "procedural", "format": "procedural"}],
    "samplers": ["rand", "MSER"], "modes": ["pixel", "patch"],
    "n_poses": [5, 10], "n_pixels": [100], "n_pts": [16], "seeds": [0, 1],
    "field": {"type": "procedural"},
}


def write(tmp_path: Path, grid) -> Path:
    path = tmp_path / "grid.yaml"
    if isinstance(grid, bytes):
        path.write_bytes(grid)
    else:
        path.write_text(grid if isinstance(grid, str) else yaml.safe_dump(grid))
    return path


def alias_bomb(levels: int = 9) -> str:
    """A grid whose `trial:` holds 9**levels strings once its aliases are expanded (a "billion laughs")."""
    lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, levels)]
    return yaml.safe_dump(GOOD) + "trial:\n" + "".join(f"  {line}\n" for line in lines)


def changed(**changes) -> dict:
    """GOOD with top-level keys replaced (or removed, with the value DELETE)."""
    grid = {**GOOD, **changes}
    return {k: v for k, v in grid.items() if v is not DELETE}


DELETE = object()
MALFORMED = {
    "unknown top-level key": (changed(n_pose=[5]), "n_pose: unknown key"),
    "unknown key in a dataset": (changed(datasets=[{"name": "lego", "format": "blender", "folder": "x"}]),
                                 "datasets.0.folder: unknown key"),
    "missing axis": (changed(samplers=DELETE), "samplers: Field required"),
    "empty axis": (changed(n_pts=[]), "n_pts: List should have at least 1 item"),
    "unknown sampler": (changed(samplers=["rand", "SURF"]), "samplers.1"),
    "unknown mode": (changed(modes=["pixels"]), "modes.0"),
    "wrong type": (changed(n_pixels=["many"]), "n_pixels.0: Input should be a valid integer"),
    "non-positive pose count": (changed(n_poses=[0, 5]), "n_poses.0: Input should be greater than 0"),
    "repeated axis value": (changed(seeds=[0, 0]), "seeds: Value error, repeated values ['0']"),
    "seed past 2**32": (changed(seeds=[0, 2**64 - 1]), "seeds.1: Input should be less than 4294967296"),
    "axis-product bomb": (changed(samplers=["rand", "ORB"], n_poses=list(range(5, 45)), n_pixels=list(range(1, 41)),
                                  n_pts=list(range(1, 41)), seeds=list(range(40))),
                          "the axes make 10,240,000 trials (2 samplers x 2 modes x 40 n_poses x 40 n_pixels x "
                          "40 n_pts x 40 seeds x 1 replicates, per dataset and resampler), more than the limit 200,000"),
    "dataset name too long": (changed(datasets=[{"name": "p" * 300, "format": "procedural"}]),
                              "datasets.0.name: String should have at most 100 characters"),
    "unknown dataset format": (changed(datasets=[{"name": "lego", "format": "colmap"}]), "datasets.0.format"),
    "absolute dataset path": (changed(datasets=[{"name": "lego", "format": "blender", "path": "/data/lego"}]),
                              "must be relative to the data root"),
    "procedural field on a real scene": (changed(datasets=[{"name": "lego", "format": "blender"}]),
                                         "field type 'procedural' exists only for procedural scenes"),
    "exact field on a real scene": (changed(datasets=[{"name": "lego", "format": "blender"}], field={"type": "exact"}),
                                    "field type 'exact' exists only for procedural scenes"),
    "GPU fraction above one": (changed(resources={"num_gpus": 2}), "resources.num_gpus"),
    "unknown trial setting": (changed(trial={"n_topp": 3}), "trial.n_topp: unknown key"),
    "axis set under trial": (changed(trial={"seed": 3}), "trial: Value error"),
    "SSIM in pixel mode": (changed(modes=["pixel", "patch"], trial={"error_metric": "ssim"}),
                           "error_metric 'ssim' compares 3x3 patches: it needs mode 'patch', not 'pixel'"),
    "unknown training setting": (changed(field={"type": "grid", "train": {"stepz": 5}}),
                                 "field.train.stepz: unknown key"),
    "unknown training setting of a dataset": (
        changed(field={"type": "grid"}, datasets=[{"name": "procedural", "format": "procedural",
                                                   "train": {"batch_ray": 5}}]),
        "datasets.0.train.batch_ray: unknown key"),
    "training settings of a dataset without training": (
        changed(datasets=[{"name": "procedural", "format": "procedural", "train": {"minutes": 1}}]),
        "datasets[0].train: training settings need field type 'grid', not 'procedural'"),
    "value TrialConfig rejects": (changed(n_poses=[3]), "n_poses (3) must be at least n_top"),
    "trial setting out of range": (changed(trial={"keep_fraction": 2}), "trial.keep_fraction: Input should be less"),
    "training setting of the wrong kind": (changed(field={"type": "grid", "train": {"clock": "gpu"}}),
                                           "field.train.clock: Input should be 'wall' or 'cpu'"),
    "training settings TrainConfig rejects": (
        changed(field={"type": "grid", "train": {"resolutions": [32, 64]}}),
        "the training settings of dataset 'procedural' (field.train, then datasets[0].train):\n  Value error, "
        "resolutions and stage_starts need the same length"),
    "a trial too large for a worker": (changed(n_poses=[5, 10**9]), "n_poses x n_pixels = 100,000,000,000 rays per "
                                       "iteration is more than the limit 16,777,216"),
    "too many samples per ray": (changed(n_pts=[10**6]), "n_pts 1,000,000 is more than the limit 4,096"),
    "dataset option typo": (changed(datasets=[{"name": "procedural", "format": "procedural",
                                               "options": {"resolutoin": 40}}]),
                            "datasets[0].options.resolutoin: not an option of the procedural loader (known: "),
    "not a mapping": ("- just\n- a list\n", "must be a mapping"),
    "not YAML": ("name: [unclosed\n", "not valid YAML"),
    "repeated key": (yaml.safe_dump(GOOD) + "n_poses: [20]\n", "repeated key 'n_poses' (first on line"),
    "repeated nested key": (yaml.safe_dump(GOOD) + "trial: {n_top: 3, n_top: 4}\n", "repeated key 'n_top'"),
    "grid named ..": (changed(name=".."), "name: Value error, '..' names no folder of its own"),
    "dataset named .": (changed(datasets=[{"name": ".", "format": "procedural"}]), "datasets.0.name: Value error"),
    "alias bomb": (alias_bomb(), "expands to more than 100,000 YAML nodes through its aliases"),
    "not UTF-8": (yaml.safe_dump(GOOD).encode() + b"description: caf\xe9\n", "not UTF-8 text"),
    "too large": (yaml.safe_dump(GOOD) + "#" * 1_000_000, "larger than 1,000,000 bytes"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_grid_is_rejected_naming_the_fault_and_the_file(tmp_path, case):
    grid, expected = MALFORMED[case]
    path = write(tmp_path, grid)
    with pytest.raises(GridError) as error:
        load_grid(path)
    assert str(path) in str(error.value)
    assert expected in str(error.value)


def test_missing_file_is_a_grid_error(tmp_path):
    with pytest.raises(GridError, match="cannot read grid file"):
        load_grid(tmp_path / "absent.yaml")


def test_expansion_is_the_product_of_the_axes_with_stable_distinct_ids(tmp_path):
    trials = expand(load_grid(write(tmp_path, GOOD)))
    assert len(trials) == 2 * 2 * 2 * 1 * 1 * 2
    assert len({t.trial_id for t in trials}) == len(trials)
    reordered = {**GOOD, "samplers": ["MSER", "rand"], "seeds": [1, 0]}
    again = {t.trial_id: t.params for t in expand(load_grid(write(tmp_path, reordered)))}
    assert again == {t.trial_id: t.params for t in trials}  # same trials, same ids, any order


def test_a_shared_setting_or_the_field_changes_every_id(tmp_path):
    ids = {t.trial_id for t in expand(load_grid(write(tmp_path, GOOD)))}
    more_iterations = {t.trial_id for t in expand(load_grid(write(tmp_path, {**GOOD, "iterations": 10})))}
    other_scene = {**GOOD, "datasets": [{"name": "procedural", "format": "procedural", "options": {"resolution": 50}}]}
    other_field = {t.trial_id for t in expand(load_grid(write(tmp_path, other_scene)))}
    assert not ids & more_iterations and not ids & other_field


def test_the_procedural_field_under_its_former_name_exact_has_the_same_field_key_and_trial_ids(tmp_path):
    from orchestrator.grid import canonical_hash, field_key

    procedural = load_grid(write(tmp_path, GOOD))
    exact = load_grid(write(tmp_path, {**GOOD, "field": {"type": "exact"}}))
    assert [t.trial_id for t in expand(procedural)] == [t.trial_id for t in expand(exact)]
    dataset = procedural.datasets[0]
    assert field_key(procedural, dataset) == field_key(exact, dataset) == canonical_hash(
        {"dataset": dataset.model_dump(exclude={"train", "trial", "image_size", "resamplers"}),
         "field": {"type": "exact", "train": {}, "checkpoint": None}})  # hashed under the former name
    assert procedural.field.recorded_type == exact.field.recorded_type == "exact"  # results rows' field column


def test_a_sampler_setting_renames_only_the_trials_of_the_samplers_that_take_it(tmp_path):
    grid = {**GOOD, "samplers": ["rand", "ORB", "ORBrand", "MSERrand"]}
    cell = lambda t: tuple(sorted((k, v) for k, v in t.params.items() if k != "orb_detector"))
    default = {cell(t): t for t in expand(load_grid(write(tmp_path, grid)))}
    opencv = {cell(t): t for t in expand(load_grid(write(tmp_path, {**grid, "trial": {"orb_detector": "opencv"}})))}
    assert len(default) == len(opencv) == 32
    for trial in default.values():
        takes_it = trial.params["sampler"] in ("ORB", "ORBrand")
        key = cell(trial)
        assert ("orb_detector" in trial.params) == takes_it  # stated at its default, or not at all
        assert (trial.trial_id != opencv[key].trial_id) == takes_it
        assert opencv[key].params.get("orb_detector") == ("opencv" if takes_it else None)


def launch(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.launch", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120, env=env)


@pytest.mark.slow
def test_dry_run_of_the_full_grid_reports_17820_trials():
    out = launch("experiments/full_grid.yaml", "--dry-run", "--data-root", str(REPO / "no-such-root"))
    assert out.returncode == 0, out.stderr
    assert "full_grid: 17,820 trials" in out.stdout
    assert "forward passes: 2.419e+11" in out.stdout
    assert "missing datasets: lego, drums, chair, fern, flower" in out.stdout
    assert "estimate:" in out.stdout


@pytest.mark.slow
def test_launch_of_a_malformed_grid_exits_2_before_ray(tmp_path):
    out = launch(str(write(tmp_path, changed(n_pose=[5]))))
    assert out.returncode == 2
    assert "n_pose: unknown key" in out.stderr and "ray" not in out.stderr.lower()


def test_launch_with_a_missing_dataset_stops_naming_it(tmp_path):
    grid = {**GOOD, "datasets": [{"name": "lego", "format": "blender"}], "field": {"type": "grid"},
            "results": {"dir": str(tmp_path / "results")}}
    out = launch(str(write(tmp_path, grid)), "--data-root", str(tmp_path / "empty"))
    assert out.returncode == 3
    assert "lego" in out.stderr and "--skip-missing" in out.stderr
    assert not (tmp_path / "results").exists()


def test_overrides_set_nested_keys_and_are_validated(tmp_path):
    path = write(tmp_path, GOOD)
    grid = load_grid(path, ["seeds=[7]", "resources.num_gpus=0.5", "trial.n_top=3"])
    assert grid.seeds == [7] and grid.resources.num_gpus == 0.5 and grid.trial == {"n_top": 3}
    with pytest.raises(GridError, match="resources.num_gpu: unknown key"):
        load_grid(path, ["resources.num_gpu=0.5"])
    with pytest.raises(GridError, match="not of the form key.sub=value"):
        load_grid(path, ["seeds"])


def test_a_datasets_own_training_settings_override_the_shared_ones_for_that_dataset_only(tmp_path):
    from orchestrator.grid import canonical_hash, field_key, train_settings

    shared = {**GOOD, "field": {"type": "grid", "train": {"minutes": 2, "batch_rays": 1024}},
              "datasets": [{"name": "procedural", "format": "procedural"},
                           {"name": "procedural_forward", "format": "procedural"}]}
    tuned = {**shared, "datasets": [shared["datasets"][0], {**shared["datasets"][1], "train": {"batch_rays": 4096}}]}
    plain, special = load_grid(write(tmp_path, shared)), load_grid(write(tmp_path, tuned))
    assert train_settings(special, special.datasets[1]) == {"minutes": 2, "batch_rays": 4096}
    assert train_settings(special, special.datasets[0]) == {"minutes": 2, "batch_rays": 1024}
    assert field_key(special, special.datasets[0]) == field_key(plain, plain.datasets[0])
    assert field_key(special, special.datasets[1]) != field_key(plain, plain.datasets[1])
    # a dataset without settings keeps the key it had before datasets could have them
    dataset = plain.datasets[0]
    assert field_key(plain, dataset) == canonical_hash({"dataset": dataset.model_dump(exclude={"train", "trial", "image_size", "resamplers"}),
                                                        "field": plain.field.model_dump()})


def test_a_datasets_own_trial_settings_apply_to_its_trials_only_and_are_checked(tmp_path):
    datasets = [{"name": "procedural", "format": "procedural"},
                {"name": "procedural_forward", "format": "procedural", "trial": {"init_rotation_deg": 15.0}}]
    grid = load_grid(write(tmp_path, {**GOOD, "trial": {"init_translation": 0.3}, "datasets": datasets}))
    plain = load_grid(write(tmp_path, {**GOOD, "trial": {"init_translation": 0.3}, "datasets": datasets[:1]}))
    by_dataset = {}
    for trial in expand(grid):
        by_dataset.setdefault(trial.params["dataset"], []).append(trial)
    assert all(t.params["init_rotation_deg"] == 15.0 and t.params["init_translation"] == 0.3
               for t in by_dataset["procedural_forward"])
    assert all("init_rotation_deg" not in t.params for t in by_dataset["procedural"])
    # the other dataset's trials keep their ids
    assert [t.trial_id for t in by_dataset["procedural"]] == [t.trial_id for t in expand(plain)]
    bad = [datasets[0], {**datasets[1], "trial": {"init_rotaton_deg": 15.0}}]
    with pytest.raises(GridError, match="datasets.1.trial.init_rotaton_deg: unknown key"):
        load_grid(write(tmp_path, {**GOOD, "datasets": bad}))
    with pytest.raises(GridError, match="set by the grid's own keys"):
        load_grid(write(tmp_path, {**GOOD, "datasets": [{**datasets[0], "trial": {"n_poses": 3}}]}))


@pytest.mark.parametrize("workers", ["0", "-1"])
def test_fewer_than_one_worker_is_refused(tmp_path, workers):
    out = launch(str(write(tmp_path, {**GOOD, "results": {"dir": str(tmp_path / "results")}})), "--workers", workers)
    assert out.returncode == 2 and f"--workers: must be at least 1, got {workers}" in out.stderr
    assert not (tmp_path / "results").exists()


@pytest.mark.slow
def test_a_cluster_launch_without_token_auth_is_refused_unless_asked_for(tmp_path):
    grid = str(write(tmp_path, {**GOOD, "results": {"dir": str(tmp_path / "results")}}))
    env = {**os.environ, "RAY_AUTH_MODE": "disabled"}
    out = launch(grid, "--address", "127.0.0.1:9", env=env)
    assert out.returncode == 2 and "RAY_AUTH_MODE=disabled" in out.stderr and "--allow-no-auth" in out.stderr
    assert not (tmp_path / "results").exists()
    for allow, expected in [(True, "goes on"), (False, "LaunchError: RAY_AUTH_MODE=disabled")]:
        # Ray reads RAY_AUTH_MODE once per process: one process per case
        check = f"from orchestrator.cluster import check_cluster_auth; check_cluster_auth({allow}); print('goes on')"
        out = subprocess.run([sys.executable, "-c", check], cwd=REPO, capture_output=True, text=True, env=env)
        assert expected in out.stdout + out.stderr


def test_a_results_location_that_cannot_be_written_is_a_message(tmp_path):
    (tmp_path / "results").write_text("a file, not a folder")
    out = launch(str(write(tmp_path, {**GOOD, "results": {"dir": str(tmp_path / "results")}})))
    assert out.returncode == 7 and f"error: cannot write results to {tmp_path / 'results'}" in out.stderr
    assert "Traceback" not in out.stderr


def test_a_resamplers_axis_multiplies_the_trials_and_the_paper_resampler_keeps_the_old_ids(tmp_path):
    plain = {t.trial_id: t for t in expand(load_grid(write(tmp_path, GOOD)))}
    grid = {**GOOD, "resamplers": ["paper", "mcl", "cem_smoothed"], "trial": {"mcl_anneal": 0.9}}
    trials = expand(load_grid(write(tmp_path, grid)))
    assert len(trials) == 3 * len(plain) and len({t.trial_id for t in trials}) == len(trials)
    by_resampler = {r: [t for t in trials if t.params.get("resampler", "paper") == r] for r in grid["resamplers"]}
    assert {t.trial_id for t in by_resampler["paper"]} == set(plain)  # unstated, as before the axis
    assert all("resampler" not in t.params and "mcl_anneal" not in t.params for t in by_resampler["paper"])
    # each trial states its own resampler's settings (the grid's value, or the default) and no other's
    assert all(t.params["mcl_anneal"] == 0.9 and t.params["mcl_translation"] == 0.1 and "cem_smoothing" not in t.params
               for t in by_resampler["mcl"])
    assert all(t.params["cem_smoothing"] == 0.7 and "mcl_anneal" not in t.params for t in by_resampler["cem_smoothed"])
    # the resampler can also be a shared trial setting
    shared = expand(load_grid(write(tmp_path, {**GOOD, "trial": {"resampler": "mcl"}})))
    assert all(t.params["resampler"] == "mcl" and "mcl_rotation_deg" in t.params for t in shared)


@pytest.mark.parametrize(("change", "fault"), [
    ({"resamplers": ["pf"]}, "resamplers.0"),
    ({"resamplers": ["mcl", "mcl"]}, "repeated values"),
    ({"resamplers": ["mcl"], "trial": {"resampler": "mcl"}}, "set by 'resamplers'"),
    ({"trial": {"resampler": "pf"}}, "trial.resampler: Input should be 'paper', 'mcl' or 'cem_smoothed'"),
    ({"datasets": [{"name": "procedural_forward", "format": "procedural"}], "resamplers": ["cem_smoothed"]},
     "forward-facing: resamplers \\['cem_smoothed'\\] work on object scenes only"),
])
def test_bad_resamplers_are_refused_naming_them(tmp_path, change, fault):
    with pytest.raises(GridError, match=fault):
        load_grid(write(tmp_path, {**GOOD, **change}))


def test_a_dataset_may_run_resamplers_of_its_own(tmp_path):
    grid = {**GOOD, "datasets": [{"name": "procedural", "format": "procedural"},
                                 {"name": "procedural_forward", "format": "procedural", "resamplers": ["paper", "mcl"]}],
            "resamplers": ["paper", "cem_smoothed"]}
    trials = expand(load_grid(write(tmp_path, grid)))
    ran = {(t.params["dataset"], t.params.get("resampler", "paper")) for t in trials}
    assert ran == {("procedural", "paper"), ("procedural", "cem_smoothed"), ("procedural_forward", "paper"),
                   ("procedural_forward", "mcl")}


def test_a_replicates_count_adds_replicate_trials_and_grids_without_it_keep_their_ids(tmp_path):
    plain = {t.trial_id: t for t in expand(load_grid(write(tmp_path, GOOD)))}
    trials = expand(load_grid(write(tmp_path, {**GOOD, "replicates": 3})))
    assert len(trials) == 3 * len(plain) and len({t.trial_id for t in trials}) == len(trials)
    assert {t.params["replicate"] for t in trials} == {0, 1, 2}
    assert not {t.trial_id for t in trials} & set(plain)  # a replicate is a new start, a new trial
    assert all("replicate" not in t.params for t in plain.values())  # unstated, as before replicates
    more = {t.trial_id: t.params for t in expand(load_grid(write(tmp_path, {**GOOD, "replicates": 5})))}
    assert {t.trial_id for t in trials} <= set(more)  # growing the count keeps the replicates already run


@pytest.mark.parametrize("replicates", [0, -1, "many"])
def test_a_bad_replicates_count_is_refused(tmp_path, replicates):
    with pytest.raises(GridError, match="replicates"):
        load_grid(write(tmp_path, {**GOOD, "replicates": replicates}))


def test_replicate_is_not_a_trial_setting_of_the_grid(tmp_path):
    with pytest.raises(GridError, match="set by the grid's own keys"):
        load_grid(write(tmp_path, {**GOOD, "trial": {"replicate": 1}}))


def test_replicates_count_towards_the_trial_limit_before_anything_is_made(tmp_path):
    with pytest.raises(GridError, match="replicates"):
        load_grid(write(tmp_path, {**GOOD, "replicates": 10**9}))
