"""The fields stage of a launch: one field per (dataset, field config), cached by a hash of both.

Trained fields live under the models location (a local path or a URI) at
``<models>/<dataset>-<field key>/field.pt``; a later launch with the same dataset and field
settings finds and reuses them. Missing ones are trained as Ray tasks, all datasets at once,
before any trial runs. The procedural scene with ``field: procedural`` needs no training; its
rendered images are cached in the models location too (``procedural-views-<hash>``,
``nerfloc_core.datasets.procedural.rendering_name``, which the one-trial command reads as well):
without train images one test view at a time, by the first trial that asks for it; with train
images all at once, here, so workers need not render them.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import ray
import torch
from ray.util.queue import Queue
from tqdm import tqdm

from nerfloc_core.datasets.procedural import rendering_name
from nerfloc_core.logs import log as logger
from nerfloc_core.train import TrainConfig, train_field
from orchestrator.grid import DatasetSpec, Grid, field_key, train_settings
from orchestrator.locations import exists, read_bytes, write_bytes
from orchestrator.runner import cache_is_lazy, load_scene_dataset
from orchestrator.scene import Scene

REPORT_SECONDS = 2.0  # a training task sends its progress to the driver at most this often


def join(location: str, *parts: str) -> str:
    """A path or URI with parts appended ("/" works for both)."""
    base = location.rstrip("/") if "://" in location else str(Path(location).resolve())
    return "/".join([base, *parts])


def scene_for(grid: Grid, dataset: DatasetSpec, data_root: str, models: str) -> Scene:
    """The scene a worker loads: a trained field at ``<models>/<dataset>-<field key>/field.pt``,
    a given checkpoint, or (``field: procedural``) the procedural scene's own field."""
    key = field_key(grid, dataset)
    checkpoint, train = None, None
    if grid.field.type == "checkpoint":
        checkpoint = grid.field.checkpoint.format(dataset=dataset.name)
    elif grid.field.type == "grid":
        checkpoint, train = join(models, f"{dataset.name}-{key}", "field.pt"), train_settings(grid, dataset)
    cache = join(models, rendering_name(dataset.name.endswith("_forward"), **dataset.options)) \
        if dataset.format == "procedural" else None
    return Scene(key, dataset, data_root, checkpoint, train, cache)


def needs_training(scene: Scene) -> bool:
    return scene.train is not None and not exists(scene.checkpoint)


def recorded_psnr(scene: Scene) -> str | None:
    """The test PSNRs (dB) a trained field's training recorded in the ``field.json`` beside it, as
    JSON (e.g. ``{"marched_1_voxels": 24.1, "n_pts_16": 17.4}``); None for the procedural field, a
    checkpoint without one, or one that cannot be read."""
    if scene.checkpoint is None:
        return None
    try:
        metadata = json.loads(read_bytes(scene.checkpoint.rsplit("/", 1)[0] + "/field.json"))
    except (OSError, ValueError):
        return None
    psnr = metadata.get("test_psnr") if isinstance(metadata, dict) else None
    return json.dumps(psnr, sort_keys=True) if isinstance(psnr, dict) and psnr else None


@ray.remote(max_retries=1)
def train_scene(scene: Scene, progress=None) -> dict:
    """Train a scene's field and store it at its location; returns the training metadata.
    ``progress``: a ``ray.util.queue.Queue`` that receives ``(dataset name, TrainProgress as a
    dict)`` at most every ``REPORT_SECONDS`` (and after the last step), or None."""
    torch.set_num_threads(max(1, int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1))))
    dataset = load_scene_dataset(scene)
    config = TrainConfig(**scene.train)
    report = reporter(progress, scene.name)
    location = scene.checkpoint
    if "://" not in location:  # local (or a shared mount): train in place, so training can resume
        return train_field(dataset, config, Path(location).parent, False, report).metadata
    with tempfile.TemporaryDirectory() as tmp:
        summary = train_field(dataset, config, tmp, False, report)
        for path in Path(tmp).iterdir():
            if path.is_file():
                write_bytes(location.rsplit("/", 1)[0] + "/" + path.name, path.read_bytes())
        return summary.metadata


def reporter(progress, name: str):
    """The ``on_progress`` of a training run that puts ``(name, TrainProgress as a dict)`` on the
    ``progress`` queue (throttled), or None without a queue. ``name``: the grid's name of the
    dataset, the one the driver knows. (A Ray ``Queue`` is falsy while empty: test for None.)"""
    if progress is None:
        return None
    return throttled(lambda p: progress.put_nowait((name, asdict(p))))


def throttled(send, seconds: float = REPORT_SECONDS, clock=time.monotonic):
    """``send`` called with a run's progress at most every ``seconds``, and always at its end
    (``fraction`` 1)."""
    last = [-math.inf]

    def report(progress) -> None:
        if progress.fraction >= 1.0 or clock() - last[0] >= seconds:
            last[0] = clock()
            send(progress)

    return report


@ray.remote(max_retries=1)
def cache_dataset(scene: Scene) -> None:
    """Render a procedural dataset into its cache, on all the node's cores (no trial runs yet)."""
    torch.set_num_threads(os.cpu_count() or 1)
    load_scene_dataset(scene)


def prepare(scenes: list[Scene], num_cpus: float, num_gpus: float, progress_bar: bool = True) -> tuple[int, int]:
    """Train missing fields and render uncached procedural datasets, all in parallel, before any
    trial runs, showing each field's training progress (``FieldsProgress``). Returns (fields
    trained, datasets cached)."""
    train = [s for s in scenes if needs_training(s)]
    render = [s for s in scenes if s not in train and s.dataset_cache and not cache_is_lazy(s.dataset_cache)
              and not exists(s.dataset_cache)]
    if train or render:
        logger.info(f"fields stage: training {', '.join(s.name for s in train) or 'nothing'}; "
              f"rendering {', '.join(s.name for s in render) or 'nothing'} into the cache")
    has_gpus = ray.cluster_resources().get("GPU", 0) > 0
    options = {"num_cpus": num_cpus, "num_gpus": num_gpus if has_gpus else 0}
    queue = Queue(actor_options={"num_cpus": 0}) if train else None
    board = FieldsProgress([s.name for s in train], progress_bar, every=25.0, rendering=[s.name for s in render])
    trained = {train_scene.options(**options).remote(s, queue): s.name for s in train}
    rendered = {cache_dataset.remote(s): s.name for s in render}
    try:
        pending = list(trained) + list(rendered)
        while pending:
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=1.0)
            for update in queue.get_nowait_batch(queue.qsize()) if queue is not None else []:
                board.update(*update)
            for ref in done:
                result = ray.get(ref)  # a failed task raises here, as before any trial runs
                if ref in trained:
                    board.finished(trained[ref], result)
                else:
                    board.rendered(rendered[ref])
            board.tick()
    finally:
        board.close()
        if queue is not None:
            queue.shutdown()
    return len(train), len(render)


class FieldsProgress:
    """The fields stage's progress, per field being trained: one bar each (step, PSNR so far, time
    left), or without bars a line for all of them every ``every`` seconds; a line when each ends.
    Datasets ``rendering`` into the cache get a line every ``every`` seconds either way (the time
    so far) and one when done. ``update(name, progress)`` takes a ``TrainProgress`` as a dict;
    ``write`` prints a line."""

    def __init__(self, names: list[str], bar: bool, every: float = 30.0, clock=time.monotonic, write=None,
                 rendering: list[str] = ()):
        self.latest: dict[str, dict] = {}
        self.bars = {name: tqdm(total=100, desc=f"train {name}", unit="%", position=i, leave=False,
                                dynamic_ncols=True, bar_format="{desc}: {bar} {percentage:3.0f}%{postfix}")
                     for i, name in enumerate(names)} if bar else {}
        self.every, self.clock, self.last_line = every, clock, clock()
        self.started, self.rendering = clock(), list(rendering)
        self.write = write or logger.info

    def update(self, name: str, progress: dict) -> None:
        self.latest[name] = progress
        if name in self.bars:
            self.bars[name].n = round(100 * progress["fraction"], 1)
            self.bars[name].set_postfix_str(describe(progress))  # refreshes the bar

    def tick(self) -> None:
        parts = [] if self.bars else [f"{name} {100 * p['fraction']:.0f}% ({describe(p)})"
                                      for name, p in self.latest.items()]
        if self.rendering:
            parts.append(f"rendering {', '.join(self.rendering)} into the cache, {self.elapsed()} so far")
        if parts and self.clock() - self.last_line >= self.every:
            self.last_line = self.clock()
            self.write("fields stage: " + "; ".join(parts))

    def elapsed(self) -> str:
        seconds = self.clock() - self.started
        return f"{seconds / 60:.1f} min" if seconds >= 90 else f"{seconds:.0f} s"

    def rendered(self, name: str) -> None:
        self.rendering.remove(name)
        self.write(f"fields stage: {name} rendered into the cache in {self.elapsed()}")

    def finished(self, name: str, metadata: dict) -> None:
        self.latest.pop(name, None)
        psnr = ", ".join(f"{k} {v:.2f}" for k, v in metadata.get("test_psnr", {}).items())
        self.write(f"fields stage: {name} trained: {metadata.get('steps')} steps in "
                   f"{metadata.get('train_wall_seconds', 0):.0f} s, test PSNR (dB) {psnr}")

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def describe(progress: dict) -> str:
    """``step 1200, test PSNR 24.10 dB, batch PSNR 25.02 dB, about 12 min left`` from a
    TrainProgress dict; the time left is the wall time so far scaled by the fraction still to do
    (the final evaluation not included)."""
    fraction, seconds = progress["fraction"], progress["wall_seconds"]
    left = seconds * (1 - fraction) / fraction if fraction > 0 else math.inf
    parts = [f"step {progress['step']}",
             *([f"test PSNR {progress['test_psnr']:.2f} dB"] if progress["test_psnr"] is not None else []),
             *([f"batch PSNR {progress['batch_psnr']:.2f} dB"] if math.isfinite(progress["batch_psnr"]) else []),
             f"evaluating {progress.get('evaluated') or ''}".strip() if fraction >= 1 else "starting" if not math.isfinite(left) else
             f"about {left / 60:.0f} min left" if left >= 90 else f"about {left:.0f} s left"]
    return ", ".join(parts)
