"""Every shipped grid loads, and each real dataset it names loads at the image size the grid states."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from orchestrator.grid import load_grid
from orchestrator.runner import load_dataset_spec

from conftest import shared_data_root

REPO = Path(__file__).resolve().parents[1]
FILES = sorted((REPO / "experiments").glob("*.yaml"))
PLANS = [f for f in FILES if "variants" in yaml.safe_load(f.read_text())]  # orchestrator.sensitivity's
GRIDS = [f for f in FILES if f not in PLANS]
STAGED = [(grid.name, index) for grid in GRIDS for index, dataset in enumerate(load_grid(grid).datasets)
          if dataset.folder and (shared_data_root() / dataset.folder).is_dir()]


def test_every_sensitivity_plan_names_a_shipped_grid_and_valid_variants(tmp_path):
    from orchestrator.sensitivity import load_plan, variant_grid

    assert [p.name for p in PLANS] == ["field_ladder.yaml", "sensitivity.yaml", "ssim.yaml", "ssim_reduced.yaml", "start_sensitivity.yaml"]
    for path in PLANS:
        plan = load_plan(path)
        base = yaml.safe_load(Path(plan["base"]).read_text())
        for variant in plan["variants"]:
            grid = tmp_path / f"{variant['name']}.yaml"
            grid.write_text(yaml.safe_dump(variant_grid(base, variant)))
            assert load_grid(grid).datasets, variant["name"]


def test_there_are_grids_and_staged_datasets_to_check():
    assert {g.name for g in GRIDS} >= {"full_grid.yaml", "quickstart.yaml", "real_data.yaml", "reproduction.yaml"}
    assert {"lego", "fern"} <= {load_grid(REPO / "experiments" / g).datasets[i].name for g, i in STAGED}


@pytest.mark.parametrize(("grid_name", "index"), STAGED)
def test_a_staged_dataset_of_a_shipped_grid_loads_at_its_documented_image_size(grid_name, index):
    dataset = load_grid(REPO / "experiments" / grid_name).datasets[index]
    assert dataset.image_size is not None, f"{grid_name}: datasets[{index}] ({dataset.name}) states no image_size"
    loaded = load_dataset_spec(dataset, str(shared_data_root()))
    assert [loaded.camera.width, loaded.camera.height] == list(dataset.image_size)


def test_a_dataset_at_another_size_than_the_grid_states_is_refused(data_root):
    from nerfloc_core.datasets import DatasetError
    from orchestrator.grid import DatasetSpec

    spec = DatasetSpec(name="lego", format="blender", options={"downscale": 4}, image_size=(200, 200))
    with pytest.raises(DatasetError, match=r"'lego' loads at 50x50 .* image_size 200x200"):
        load_dataset_spec(spec, str(data_root))
