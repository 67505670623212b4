"""What a worker does: load a scene (dataset and field) once, run trials in it, return plain values.

A scene is an :class:`orchestrator.scene.Scene`. A trial outcome is a dict ``{"trial_id", "status": "ok" | "failed", "metrics", "iterations",
"error_message"}`` (a tracking trial's also ``"frames"``): failures are values, never exceptions.
"""

from __future__ import annotations

import json
import math
import tempfile
import traceback
from pathlib import Path

import numpy as np

from nerfloc_core import datasets
from nerfloc_core.datasets.procedural import LazyViews, lazy_rendering, rendering_from_bytes, rendering_to_bytes
from nerfloc_core.fields.io import finite_field, load_field
from nerfloc_core.fields.procedural import ProceduralField
from nerfloc_core.localise import QUERY_SPLIT, TrialConfig, resolve_query_view, run_trial, run_trials_batched
from nerfloc_core.track import LOST_PCT, MotionModel, path_sequence, track_sequence, view_sequence
from orchestrator import records
from orchestrator.grid import REPLICATE_STRIDE, DatasetSpec
from orchestrator.scene import Scene
from orchestrator.locations import Files, exists, is_local, open_location, read_bytes, write_bytes

METRICS = records.names(records.TRIAL_COLUMNS, source="result")  # TrialResult attributes an outcome carries
ITERATION_FIELDS = records.names(records.ITERATION_COLUMNS, source="result")
FRAME_FIELDS = records.names(records.FRAME_COLUMNS, source="result")  # FrameResult attributes (pose_json: its pose)
ERRORS = tuple(c.name for c in records.POSE_ERRORS)


def load_dataset_spec(spec: DatasetSpec, data_root: str):
    """The SceneDataset of a grid's dataset entry (``nerfloc_core.datasets.load_dataset``), checked
    against its ``image_size``."""
    return check_image_size(spec, datasets.load_dataset(spec.name, spec.format, data_root, spec.path, **spec.options))


def check_image_size(spec: DatasetSpec, dataset):
    """The dataset, if its images are the grid entry's documented ``image_size`` (width, height)."""
    size = [dataset.camera.width, dataset.camera.height]
    if spec.image_size is not None and size != list(spec.image_size):
        raise datasets.DatasetError(
            f"dataset {spec.name!r} loads at {size[0]}x{size[1]} with options {spec.options}, but the grid says "
            f"image_size {spec.image_size[0]}x{spec.image_size[1]}: change its options (downscale, factor) or image_size")
    return dataset


def load_scene_dataset(scene: Scene):
    """The scene's dataset, from its rendered cache when it has one: a procedural rendering
    without train images renders each test view the first time a trial asks for it
    (``nerfloc_core.datasets.procedural.cached_rendering``)."""
    cache, spec = scene.dataset_cache, scene.dataset
    if cache and spec.format == "procedural" and cache_is_lazy(cache):
        return lazy_rendering(cache, spec.name.endswith("_forward"), Files, **spec.options)
    if cache and exists(cache):
        return rendering_from_bytes(read_bytes(cache))
    dataset = load_dataset_spec(spec, scene.data_root)
    if cache:
        write_bytes(cache, rendering_to_bytes(dataset))
    return dataset


def cache_is_lazy(cache: str) -> bool:
    """A procedural rendering's cache that is a folder of views (``rendering_name`` without ``.pt``)."""
    return not cache.endswith(".pt")


def query_views(dataset, configs) -> None:
    """Render (or read) the test views ``configs`` (TrialConfigs) will use, before their trials
    time themselves, where the dataset renders its views lazily."""
    views = dataset.images.get(QUERY_SPLIT)
    if isinstance(views, LazyViews):
        for view in {resolve_query_view(config, dataset) for config in configs}:
            if 0 <= view < len(views):  # else the trial says what is wrong
                views[view]


def load_scene_field(scene: Scene, device: str):
    """The scene's field on ``device``: its checkpoint, or the procedural scene's own field."""
    if scene.checkpoint is None:
        return ProceduralField().to(device)
    fs, path = open_location(scene.checkpoint)
    if is_local(fs):
        return finite_field(load_field(path, device)[0], scene.checkpoint)
    with tempfile.TemporaryDirectory() as tmp:  # a checkpoint on an object store: fetch it first
        local = Path(tmp) / Path(path).name
        local.write_bytes(read_bytes(scene.checkpoint))
        return finite_field(load_field(local, device)[0], scene.checkpoint)


def failure(trial_id: str, error: BaseException) -> dict:
    text = "".join(traceback.format_exception_only(type(error), error)).strip()
    return {"trial_id": trial_id, "status": "failed", "metrics": {}, "iterations": [],
            "error_message": f"{text}\n{traceback.format_exc(limit=-3)}"[:4000]}


def success(trial_id: str, result) -> dict:
    """The outcome of a finished trial: ok, or failed if an error it reports is not finite."""
    metrics = {k: getattr(result, k) for k in METRICS}
    bad = {k: v for k, v in metrics.items() if isinstance(v, float) and not math.isfinite(v)}
    if bad:
        return {"trial_id": trial_id, "status": "failed", "metrics": {}, "iterations": [],
                "error_message": f"non-finite result {bad}: the field or the scene gives NaN or inf"}
    return {"trial_id": trial_id, "status": "ok", "error_message": None, "metrics": metrics,
            "iterations": [{k: getattr(it, k) for k in ITERATION_FIELDS} for it in result.iterations]}


def check_pixel_count(config, dataset) -> None:
    """A trial may not ask for more pixels than an image has: the sampler would render fewer, and
    the tables would group the trial under the number asked for."""
    camera = dataset.camera
    if config.n_pixels > camera.height * camera.width:
        raise ValueError(f"n_pixels {config.n_pixels} is more than the {camera.width}x{camera.height} = "
                         f"{camera.height * camera.width} pixels of {dataset.name!r}'s images")


class LocaliseRunner:
    """Runs trials of Algorithm 1 (nerfloc_core.localise) in a loaded scene."""

    def __init__(self, batch_trials: int = 1):
        self.batch_trials = batch_trials

    def load(self, scene: Scene, device: str):
        return load_scene_field(scene, device), load_scene_dataset(scene)

    def run(self, loaded, trials: list[tuple[str, dict]], device: str) -> list[dict]:
        """Outcomes of ``trials`` ((trial_id, TrialConfig kwargs) pairs), ``batch_trials`` at a time."""
        field, dataset = loaded
        outcomes = []
        for start in range(0, len(trials), self.batch_trials):
            chunk = trials[start:start + self.batch_trials]
            try:
                configs = [TrialConfig(**params) for _, params in chunk]
                for config in configs:
                    check_pixel_count(config, dataset)
                query_views(dataset, configs)
                if len(chunk) == 1:
                    results = [run_trial(configs[0], field, dataset, device)]
                else:
                    results = run_trials_batched(configs, field, dataset, device)
                outcomes += [success(trial_id, r) for (trial_id, _), r in zip(chunk, results)]
            except Exception as error:  # noqa: BLE001 - a failed trial is a value
                outcomes += [failure(trial_id, error) for trial_id, _ in chunk]
        return outcomes


class TrackRunner(LocaliseRunner):
    """Runs tracking trials (nerfloc_core.track) in a loaded scene: each trial's params are
    TrialConfig kwargs with its sequence settings under ``sequence`` (``TrialSpec.work``). The
    sequences last made are kept (every sampler and budget of a replicate tracks the same one,
    and a path's frames are rendered once)."""

    KEPT_SEQUENCES = 8

    def __init__(self):
        super().__init__(batch_trials=1)
        self.sequences = {}  # (id of the loaded scene, sequence settings, replicate) -> (Sequence, start view)

    def run(self, loaded, trials: list[tuple[str, dict]], device: str) -> list[dict]:
        outcomes = []
        for trial_id, work in trials:
            try:
                outcomes.append(tracked(trial_id, *track(loaded, work, device, self.sequence)))
            except Exception as error:  # noqa: BLE001 - a failed trial is a value
                outcomes.append(failure(trial_id, error))
        return outcomes

    def sequence(self, loaded, settings: dict, replicate: int):
        """:func:`trial_sequence`, made once while it is among the last KEPT_SEQUENCES asked for."""
        key = (id(loaded), tuple(sorted((k, settings[k]) for k in SEQUENCE_MAKING)), replicate)
        if key not in self.sequences:
            while len(self.sequences) >= self.KEPT_SEQUENCES:
                del self.sequences[next(iter(self.sequences))]
            self.sequences[key] = trial_sequence(loaded, settings, replicate)
        return self.sequences[key]


SEQUENCE_MAKING = ("kind", "length", "start_view", "split", "path_rotation_deg", "path_translation")  # what a sequence's frames depend on


def track(loaded, work: dict, device: str, sequence_of=None):
    """The TrackResult of one tracking trial (``TrialSpec.work``) and its query view (a path's
    first test view, or None); ``sequence_of(loaded, settings, replicate)`` makes its sequence
    (default :func:`trial_sequence`)."""
    field, dataset = loaded
    params = dict(work)
    settings = params.pop("sequence")
    config = TrialConfig(**params)
    check_pixel_count(config, dataset)
    replicate = config.replicate or 0
    sequence, start = (sequence_of or trial_sequence)(loaded, settings, replicate)
    motion = MotionModel(settings["motion_rotation_deg"], settings["motion_translation"], settings["constant_velocity"])
    result = track_sequence(config.model_copy(update={"replicate": None}), field, dataset, sequence, motion,
                            settings["first_iterations"], device, first_replicate=replicate * REPLICATE_STRIDE)
    return result, start


def trial_sequence(loaded, settings: dict, replicate: int):
    """(the Sequence replicate ``replicate`` tracks in ``loaded`` = (field, dataset), its first test
    view or None): a path from test
    view ``start_view + replicate`` (mod the test views), or ``length`` views from the
    ``start_view + replicate``-th (a ValueError naming the dataset where there are fewer)."""
    field, dataset = loaded
    length = settings["length"]
    if settings["kind"] == "path":
        view = (settings["start_view"] + replicate) % len(dataset.poses[QUERY_SPLIT])
        return path_sequence(field, dataset, length, view, settings["path_rotation_deg"],
                             settings["path_translation"]), view
    first = settings["start_view"] + replicate
    sequence = view_sequence(dataset, settings["split"], length, first)
    if len(sequence.names) < length:
        raise ValueError(f"{dataset.name!r}: the {settings['split']!r} views from the {first}-th have "
                         f"{len(sequence.names)} frames, not {length} (lower sequence.length, start_view or replicates)")
    return sequence, None


def tracked(trial_id: str, result, start: int | None) -> dict:
    """The outcome of a tracked sequence (a TrackResult from test view ``start``): the trials row's
    summary (errors: means over the frames after the first; forward passes and seconds: sums over
    every frame; frames lost, forward passes per frame) and a frames row per frame; failed if an
    error is not finite."""
    later = result.later()
    means = {k: float(np.mean([getattr(f, k) for f in later])) if all(getattr(f, k) is not None for f in later)
             else None for k in ERRORS}
    frames = [{k: getattr(f, k) for k in FRAME_FIELDS if k != "pose_json"} | {"pose_json": json.dumps(f.pose_opengl)}
              for f in result.frames]
    passes = [f.forward_passes for f in result.frames]
    metrics = {k: None for k in METRICS} | means | {
        "query_view": start, "forward_passes": sum(passes), "wall_seconds": sum(f.wall_seconds for f in result.frames),
        "frames_lost": None if means["error_pct"] is None else sum(f.error_pct > LOST_PCT for f in later),
        "forward_passes_per_frame": float(np.mean(passes))}
    bad = {k: v for k, v in means.items() if v is not None and not math.isfinite(v)}
    if bad:
        return {"trial_id": trial_id, "status": "failed", "metrics": {}, "iterations": [], "frames": [],
                "error_message": f"non-finite result {bad}: the field or the scene gives NaN or inf"}
    return {"trial_id": trial_id, "status": "ok", "error_message": None, "metrics": metrics, "iterations": [],
            "frames": frames}


class NoopRunner:
    """Trials that do nothing: measures the scheduling overhead alone (benchmarks, tests)."""

    def load(self, scene: Scene, device: str):
        return None

    def run(self, loaded, trials: list[tuple[str, dict]], device: str) -> list[dict]:
        return [{"trial_id": trial_id, "status": "ok", "error_message": None, "metrics": {}, "iterations": []}
                for trial_id, _ in trials]
