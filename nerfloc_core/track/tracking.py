"""Tracking a moving camera: Algorithm 1 on a sequence of frames, each started from the last estimate.

The first frame is an ordinary trial (its particles drawn from the training poses' range). Every
later frame starts from a motion model's prediction: the previous estimate composed with the last
inter-frame motion (constant velocity; the previous estimate alone on the second frame, or with
``constant_velocity`` off), spread by Gaussian noise of :class:`MotionModel`'s size. The
prediction and the noise live in the particles' own parametrisation, the one the scene kind's
resampler works in (:class:`~nerfloc_core.localise.ParticleSearch`), so that CEM, pick-and-perturb
and MCL take the start as they take a drawn one:

- object scenes: spherical particles ``(theta, phi, r)`` (CEM's Gaussian is over them, and every
  particle looks at the origin without roll); the velocity is the change of (theta, phi, r), the
  noise ``rotation_deg`` on theta and phi and ``translation`` on r (the resamplers' own
  :func:`~nerfloc_core.localise.resamplers.perturb_spherical`);
- forward-facing scenes: poses, as pick-and-perturb's; the velocity is the camera-frame motion
  ``T_{k-1}^-1 T_k`` applied again, the noise ``rotation_deg`` about the camera's axes and
  ``translation`` in world units (:func:`~nerfloc_core.localise.poses.perturb_poses`).

A frame's estimate is its highest-weight particle; its errors are a trial's (Section 5.1, mean
over the top ``n_top`` particles). Frame k runs the sequence's TrialConfig (its own ``iterations``,
``first_iterations`` for frame 0) as replicate ``first_replicate + k`` of its seed: its pixels and
particles come from their own stream, and its motion noise from
``SeedSequence([seed, crc32(dataset), TRACK_STREAM, first_replicate + k])`` (``first_replicate`` 0
unless independent sequences of one seed are wanted).

Sequences (:class:`Sequence`): a smooth path rendered from a field (:func:`path_sequence`), a
dataset's views in name order (:func:`view_sequence`), or a folder of photos with no ground truth
(:func:`folder_sequence`). The command line is :mod:`nerfloc_core.cli.track`::

    python -m nerfloc_core.track --dataset procedural --field procedural --sampler MSERrand --frames 10 --json out.json
"""

from __future__ import annotations

import math
import re
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from nerfloc_core.datasets.images import DatasetError, read_image
from nerfloc_core.fields.base import Field
from nerfloc_core.localise import TEN_PERCENT, TrialConfig, run_trial
from nerfloc_core.photo import OPENGL_TO_OPENCV, fitted_photo, photo_scene
from nerfloc_core.localise.poses import perturb_poses, pose_spherical, spherical_from_pose, wrap_degrees
from nerfloc_core.localise.resamplers import perturb_spherical, spherical_particles
from nerfloc_core.scene import Camera, SceneDataset

TRACK_STREAM = zlib.crc32(b"track")  # tags the entropy of a frame's motion noise
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
PATH_PTS = 128  # samples per ray of a rendered path's frames (the procedural datasets' IMAGE_PTS)
LOST_PCT = TEN_PERCENT  # a frame whose error is above this has lost track


@dataclass(frozen=True)
class MotionModel:
    """The spread of a later frame's start about its prediction (standard deviations; see the module)."""

    rotation_deg: float = 2.0
    translation: float = 0.05
    constant_velocity: bool = True

    def __post_init__(self):
        for name in ("rotation_deg", "translation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"motion noise {name} must be a number >= 0, got {value!r}")


@dataclass(frozen=True)
class Sequence:
    """Frames to track, in order: images (F, H, W, 3) float32 in [0, 1], poses (F, 4, 4)
    camera-to-world, OpenGL axes (NaN where unknown), their names, the camera that took them."""

    images: torch.Tensor
    poses: torch.Tensor
    names: list[str]
    camera: Camera
    source: str  # "path", "views:<split>" or "folder:<dir>"

    def __post_init__(self):
        n = len(self.images)
        if n < 2:
            raise ValueError(f"a sequence needs at least 2 frames, {self.source} has {n}")
        if self.poses.shape != (n, 4, 4) or len(self.names) != n:
            raise ValueError(f"{self.source}: {n} images but poses {tuple(self.poses.shape)} and {len(self.names)} names")
        if self.images.shape[1:3] != (self.camera.height, self.camera.width):
            raise ValueError(f"{self.source}: frames are {self.images.shape[2]}x{self.images.shape[1]}, the camera "
                             f"{self.camera.width}x{self.camera.height}")


@dataclass
class FrameResult:
    frame: int
    name: str
    pose_opengl: list  # (4, 4) the estimate: the highest-weight particle of the last iteration
    pose_opencv: list  # (4, 4) the same, OpenCV camera axes
    truth_opengl: list | None  # (4, 4) the ground truth, None where unknown
    predicted_opengl: list | None  # (4, 4) the motion model's prediction the start spread about; None: frame 0
    error_pct: float | None  # Section 5.1 errors of the top n_top particles (None without ground truth)
    translation_error_pct: float | None
    rotation_error_pct: float | None
    rotation_error_deg: float | None
    forward_passes: int
    iterations: int
    wall_seconds: float


@dataclass
class TrackResult:
    config: TrialConfig
    motion: MotionModel
    source: str
    frames: list[FrameResult]

    def later(self) -> list[FrameResult]:
        return self.frames[1:]

    def summary_numbers(self) -> dict:
        """Over the frames after the first: mean error, frames lost (error above LOST_PCT), and
        over all frames: forward passes per frame (errors None without ground truth)."""
        errors = [f.error_pct for f in self.later() if f.error_pct is not None]
        return {"mean_error_pct_after_first": float(np.mean(errors)) if errors else None,
                "frames_lost": sum(e > LOST_PCT for e in errors) if errors else None,
                "forward_passes_per_frame": float(np.mean([f.forward_passes for f in self.frames]))}

    def to_dict(self) -> dict:
        return {"config": self.config.model_dump(), "motion": asdict(self.motion), "source": self.source,
                **self.summary_numbers(), "frames": [asdict(f) for f in self.frames]}


# ---- the motion model -----------------------------------------------------------------------

def as_particle(pose: np.ndarray, kind: str) -> np.ndarray:
    """A pose (4, 4) as a particle of the scene kind: spherical (3,) or the pose itself."""
    return spherical_from_pose(pose) if kind == "object" else np.asarray(pose, np.float64)


def as_pose(particle: np.ndarray, kind: str) -> np.ndarray:
    return pose_spherical(*particle) if kind == "object" else particle


def prediction(previous: np.ndarray, before: np.ndarray | None, kind: str, motion: MotionModel) -> np.ndarray:
    """The predicted particle of the next frame from the last two estimates (particles; ``before``
    None on the second frame): the last one moved again by the last motion, or itself."""
    if before is None or not motion.constant_velocity:
        return previous
    if kind == "object":
        step = previous - before
        step[0] = wrap_degrees(step[0])
        return spherical_particles((previous + step)[None])[0]
    return previous @ np.linalg.inv(before) @ previous


def start_particles(predicted: np.ndarray, kind: str, motion: MotionModel, n: int,
                    rng: np.random.Generator) -> np.ndarray:
    """n particles spread about the predicted one: (n, 3) spherical or (n, 4, 4) poses."""
    copies = np.repeat(predicted[None], n, axis=0)
    if kind == "object":
        return perturb_spherical(copies, motion.rotation_deg, motion.translation, rng)
    return perturb_poses(copies, motion.rotation_deg, motion.translation, rng)


def motion_generator(config: TrialConfig, frame: int) -> np.random.Generator:
    entropy = [config.seed, zlib.crc32(config.dataset.encode()), TRACK_STREAM, frame]
    return np.random.default_rng(np.random.SeedSequence(entropy))


# ---- tracking -------------------------------------------------------------------------------

def frame_config(config: TrialConfig, frame: int, first_iterations: int | None, first_replicate: int = 0) -> TrialConfig:
    """Frame ``frame``'s trial: the sequence's config as replicate ``first_replicate + frame`` of
    its seed, on the frame (the only test view of its scene)."""
    update = {"query_view": 0, "replicate": first_replicate + frame}
    if frame == 0 and first_iterations is not None:
        update["iterations"] = first_iterations
    return TrialConfig(**(config.model_dump() | update))


def check_track(config: TrialConfig, sequence: Sequence, first_iterations: int | None) -> None:
    if config.replicate is not None:
        raise ValueError("a tracked sequence's frames are the replicates 0, 1, ... of its seed: leave replicate unset")
    if first_iterations is not None and first_iterations < 1:
        raise ValueError(f"first_iterations must be at least 1, got {first_iterations}")


@torch.no_grad()
def track_sequence(config: TrialConfig, field: Field, dataset: SceneDataset, sequence: Sequence,
                   motion: MotionModel = MotionModel(), first_iterations: int | None = None,
                   device=None, first_replicate: int = 0) -> TrackResult:
    """Localise every frame of ``sequence`` in order (see the module); ``dataset`` gives the scene
    kind and the training poses' range of the first frame."""
    check_track(config, sequence, first_iterations)
    kind, estimates, frames = dataset.kind, [], []
    for k in range(len(sequence.names)):
        frame = frame_config(config, k, first_iterations, first_replicate)
        scene = photo_scene(dataset, sequence.images[k], sequence.camera, sequence.poses[k], sequence.names[k])
        predicted = start = None
        if k > 0:
            predicted = prediction(estimates[-1], estimates[-2] if k > 1 else None, kind, motion)
            start = start_particles(predicted, kind, motion, frame.n_poses, motion_generator(config, frame.replicate))
        began = time.perf_counter()
        result = run_trial(frame, field, scene, device=device, start=start)
        best = np.array(result.top_poses[0])
        estimates.append(as_particle(best, kind))
        frames.append(frame_result(k, sequence, best, None if predicted is None else as_pose(predicted, kind),
                                   result, time.perf_counter() - began))
    return TrackResult(config=config, motion=motion, source=sequence.source, frames=frames)


def finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def frame_result(k: int, sequence: Sequence, best: np.ndarray, predicted: np.ndarray | None, result,
                 wall: float) -> FrameResult:
    truth = sequence.poses[k].double().numpy()
    known = bool(np.isfinite(truth).all())
    return FrameResult(
        frame=k, name=sequence.names[k], pose_opengl=best.tolist(), pose_opencv=(best @ OPENGL_TO_OPENCV).tolist(),
        truth_opengl=truth.tolist() if known else None,
        predicted_opengl=None if predicted is None else predicted.tolist(),
        error_pct=finite_or_none(result.error_pct), translation_error_pct=finite_or_none(result.translation_error_pct),
        rotation_error_pct=finite_or_none(result.rotation_error_pct),
        rotation_error_deg=finite_or_none(result.rotation_error_deg),
        forward_passes=result.forward_passes, iterations=result.config.iterations, wall_seconds=wall)


# ---- sequences ------------------------------------------------------------------------------

def path_poses(start: np.ndarray, kind: str, n_frames: int, rotation_deg: float, translation: float) -> np.ndarray:
    """(n_frames, 4, 4) poses of a smooth path from ``start`` (4, 4), one steady step per frame.
    Object scenes: an orbit arc, azimuth ``+rotation_deg`` and elevation ``+rotation_deg / 4`` per
    frame at a constant radius (``translation`` unused). Forward-facing: the camera-frame motion
    ``M`` (a shift of ``translation`` along the camera's x axis, then a turn of ``rotation_deg``
    about its y axis) applied once per frame, ``start @ M^k``."""
    steps = np.arange(n_frames, dtype=np.float64)
    if kind == "object":
        theta, phi, radius = spherical_from_pose(start)
        return pose_spherical(theta + rotation_deg * steps, phi - rotation_deg / 4 * steps, radius)
    step = np.eye(4)
    step[:3, :3] = Rotation.from_rotvec([0.0, rotation_deg, 0.0], degrees=True).as_matrix()
    step[0, 3] = translation
    return np.stack([np.asarray(start, np.float64) @ np.linalg.matrix_power(step, k) for k in range(n_frames)])


def path_sequence(field: Field, dataset: SceneDataset, n_frames: int, start_view: int = 0,
                  rotation_deg: float = 2.0, translation: float = 0.02, n_pts: int = PATH_PTS) -> Sequence:
    """A smooth path (:func:`path_poses`) from test view ``start_view``, its frames rendered from
    ``field`` with ``n_pts`` samples per ray; every frame has its ground truth."""
    from nerfloc_core.datasets.procedural import render_views

    if n_frames < 2:
        raise ValueError(f"a sequence needs at least 2 frames, --frames is {n_frames}")
    test = dataset.poses["test"]
    if not 0 <= start_view < len(test):
        raise ValueError(f"start view {start_view} is outside the test split of {dataset.name!r} (0..{len(test) - 1})")
    poses = torch.tensor(path_poses(test[start_view].double().numpy(), dataset.kind, n_frames, rotation_deg,
                                    translation), dtype=torch.float32)
    device = next(iter(field.parameters()), torch.empty(0)).device
    images = render_views(field, dataset.camera, poses.to(device), n_pts).cpu()
    return Sequence(images=images, poses=poses, names=[f"path_{k:03d}" for k in range(n_frames)],
                    camera=dataset.camera, source="path")


def natural_key(name: str) -> list:
    """Sort key ordering r_2 before r_10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def view_sequence(dataset: SceneDataset, split: str = "test", n_frames: int | None = None,
                  start_view: int = 0) -> Sequence:
    """A dataset's views in name order (``split`` "all": every split's, merged), from the
    ``start_view``-th, at most ``n_frames``; the dataset's poses are the ground truth."""
    splits = sorted(dataset.images) if split == "all" else [split]
    views = [(name, image, pose) for s in splits for name, image, pose in
             zip(dataset.names[s], *dataset.split(s))]
    views.sort(key=lambda view: natural_key(view[0]))
    views = views[start_view:][:n_frames]
    if len(views) < 2:
        raise ValueError(f"a sequence needs at least 2 frames: {split!r} of {dataset.name!r} from view {start_view} "
                         f"has {len(views)}")
    names, images, poses = zip(*views)
    return Sequence(images=torch.stack(images), poses=torch.stack(poses), names=list(names), camera=dataset.camera,
                    source=f"views:{split}")


def image_paths(folder: str | Path) -> list[Path]:
    """The image files of a folder in name order; a DatasetError naming any other file."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"image folder not found: {folder}")
    files = sorted((p for p in folder.iterdir() if not p.name.startswith(".")), key=lambda p: natural_key(p.name))
    others = [p.name for p in files if p.suffix.lower() not in IMAGE_SUFFIXES]
    if others:
        raise DatasetError(f"{folder} holds files that are not images ({'/'.join(IMAGE_SUFFIXES)}): {others}")
    return files


def folder_sequence(folder: str | Path, camera: Camera, focal: float | None = None) -> Sequence:
    """A folder of photos in name order, each fitted to ``camera`` as :mod:`nerfloc_core.photo`
    fits one; they must share one size. No ground truth (NaN poses)."""
    files = image_paths(folder)
    if len(files) < 2:
        raise ValueError(f"a sequence needs at least 2 frames, {folder} has {len(files)} images")
    sizes = [read_image(path).shape[:2] for path in files]
    for path, size in zip(files, sizes):
        if size != sizes[0]:
            raise DatasetError(f"frames of different sizes: {path} is {size[1]}x{size[0]}, {files[0]} "
                               f"{sizes[0][1]}x{sizes[0][0]}")
    fitted = [fitted_photo(path, camera, focal) for path in files]
    return Sequence(images=torch.stack([image for image, _ in fitted]), poses=torch.full((len(files), 4, 4), math.nan),
                    names=[path.name for path in files], camera=fitted[0][1], source=f"folder:{folder}")
