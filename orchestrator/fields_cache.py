"""The fields stage of a launch: one field per (dataset, field config), cached by a hash of both.

Trained fields live under the models location (a local path or a URI) at
``<models>/<dataset>-<field key>/field.pt``; a later launch with the same dataset and field
settings finds and reuses them. Missing ones are trained as Ray tasks, all datasets at once,
before any trial runs. The procedural scene with ``field: exact`` needs no training; its
rendered images are cached in the same place (``dataset-<code hash>.pt``) so workers need not
render them.
"""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path

import ray

from orchestrator.grid import DatasetSpec, Grid, field_key, train_settings
from orchestrator.runner import exists, load_scene_dataset, write_bytes


def join(location: str, *parts: str) -> str:
    """A path or URI with parts appended ("/" works for both)."""
    base = location.rstrip("/") if "://" in location else str(Path(location).resolve())
    return "/".join([base, *parts])


def scene_for(grid: Grid, dataset: DatasetSpec, data_root: str, models: str) -> dict:
    """The plain-data scene a worker loads (see orchestrator.runner)."""
    key = field_key(grid, dataset)
    folder = join(models, f"{dataset.name}-{key}")
    if grid.field.type == "exact":
        field = {"type": "exact"}
    elif grid.field.type == "checkpoint":
        field = {"type": "checkpoint", "location": grid.field.checkpoint.format(dataset=dataset.name)}
    else:
        field = {"type": "checkpoint", "location": join(folder, "field.pt"), "train": train_settings(grid, dataset)}
    cache = join(folder, f"dataset-{procedural_version()}.pt") if dataset.format == "procedural" else None
    return {"key": key, "dataset": dataset.model_dump(), "data_root": data_root, "field": field,
            "dataset_cache": cache}


def procedural_version() -> str:
    """A hash of the procedural scene's code: a cached rendering is reused only by the same code."""
    from importlib.util import find_spec

    return hashlib.sha256(Path(find_spec("nerfloc_core.datasets.procedural").origin).read_bytes()).hexdigest()[:12]


def needs_training(scene: dict) -> bool:
    return "train" in scene["field"] and not exists(scene["field"]["location"])


def train_config(settings: dict):
    """A TrainConfig from YAML settings (lists become the tuples TrainConfig uses)."""
    from nerfloc_core.train import TrainConfig

    return TrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()})


@ray.remote(max_retries=1)
def train_scene(scene: dict) -> dict:
    """Train a scene's field and store it at its location; returns the training metadata."""
    import torch

    from nerfloc_core.train import train_field

    torch.set_num_threads(max(1, int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1))))
    dataset = load_scene_dataset(scene)
    location = scene["field"]["location"]
    if "://" not in location:  # local (or a shared mount): train in place, so training can resume
        return train_field(dataset, train_config(scene["field"]["train"]), Path(location).parent, False).metadata
    with tempfile.TemporaryDirectory() as tmp:
        summary = train_field(dataset, train_config(scene["field"]["train"]), tmp, False)
        for path in Path(tmp).iterdir():
            if path.is_file():
                write_bytes(location.rsplit("/", 1)[0] + "/" + path.name, path.read_bytes())
        return summary.metadata


@ray.remote(max_retries=1)
def cache_dataset(scene: dict) -> None:
    """Render a procedural dataset into its cache, on all the node's cores (no trial runs yet)."""
    import os

    import torch

    torch.set_num_threads(os.cpu_count() or 1)
    load_scene_dataset(scene)


def prepare(scenes: list[dict], num_cpus: float, num_gpus: float) -> tuple[int, int]:
    """Train missing fields and render uncached procedural datasets, all in parallel, before any
    trial runs. Returns (fields trained, datasets cached)."""
    train = [s for s in scenes if needs_training(s)]
    render = [s for s in scenes if s not in train and s["dataset_cache"] and not exists(s["dataset_cache"])]
    if train or render:
        print(f"fields stage: training {', '.join(s['dataset']['name'] for s in train) or 'nothing'}; "
              f"rendering {', '.join(s['dataset']['name'] for s in render) or 'nothing'} into the cache", flush=True)
    has_gpus = ray.cluster_resources().get("GPU", 0) > 0
    options = {"num_cpus": num_cpus, "num_gpus": num_gpus if has_gpus else 0}
    ray.get([train_scene.options(**options).remote(s) for s in train] + [cache_dataset.remote(s) for s in render])
    return len(train), len(render)

