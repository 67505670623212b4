"""LLFF forward-facing scenes: ``poses_bounds.npy`` plus ``images_<factor>/`` (as nerf-pytorch loads them).

Each row of ``poses_bounds.npy`` is a 3x5 matrix (3x4 camera-to-world with columns
[down, right, back], plus a column [H, W, focal] at full resolution) and two depth bounds, rows
in sorted image-name order. Loading follows nerf-pytorch's ``load_llff_data`` with
``bd_factor=0.75``, ``recenter=True``, ``spherify=False`` and ``llffhold=8``: columns swapped to
[right, up, back], positions scaled by ``1 / (0.75 * min bound)``, poses recentred on their
average, every 8th image (0, 8, 16, ...) held out as the test split, and rays rendered in NDC with
near 0, far 1. Only ``images_<factor>/`` is read; full-size ``images/`` may be absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from nerfloc_core.datasets.images import DatasetError, read_image
from nerfloc_core.scene import Camera, SceneDataset

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
BOUND_FACTOR = 0.75
HOLDOUT_EVERY = 8


def normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def view_matrix(z: np.ndarray, up: np.ndarray, position: np.ndarray) -> np.ndarray:
    """(3, 4) camera-to-world with back axis ``z``, roughly ``up``, at ``position``."""
    z = normalize(z)
    x = normalize(np.cross(up, z))
    y = normalize(np.cross(z, x))
    return np.stack([x, y, z, position], axis=1)


def average_pose(poses: np.ndarray) -> np.ndarray:
    """(4, 4): mean position, summed back and up axes (nerf-pytorch's ``poses_avg``). poses: (n, 3, 4)."""
    average = np.eye(4)
    average[:3] = view_matrix(poses[:, :, 2].sum(0), poses[:, :, 1].sum(0), poses[:, :, 3].mean(0))
    return average


def recenter(poses: np.ndarray) -> np.ndarray:
    """(n, 3, 4) -> (n, 4, 4) poses expressed in the frame of their average pose."""
    homogeneous = np.tile(np.eye(4), (poses.shape[0], 1, 1))
    homogeneous[:, :3] = poses
    return np.linalg.inv(average_pose(poses)) @ homogeneous


def read_poses_bounds(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(poses (n, 3, 4) [down, right, back] columns, hwf (n, 3) full-size H, W, focal, bounds (n, 2))."""
    if not path.is_file():
        raise DatasetError(f"poses file not found: {path}")
    try:
        rows = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        raise DatasetError(f"corrupt poses file {path}: {error}") from error
    if rows.ndim != 2 or rows.shape[1] != 17 or not np.all(np.isfinite(rows)):
        raise DatasetError(f"poses file {path} must be a finite (n, 17) array, got shape {rows.shape}")
    if not np.all(rows[:, 15:] > 0):  # the scene is scaled by 1 / the smallest bound
        raise DatasetError(f"poses file {path}: depth bounds (columns 15, 16) must be positive, "
                           f"got {rows[:, 15:].min():g} in row {int(np.argmin(rows[:, 15:].min(axis=1)))}")
    if not np.all(rows[:, 14] > 0):  # rays divide by it
        raise DatasetError(f"poses file {path}: focal lengths (column 14) must be positive, "
                           f"got {rows[:, 14].min():g} in row {int(np.argmin(rows[:, 14]))}")
    matrices = rows[:, :15].reshape(-1, 3, 5)
    return matrices[:, :, :4], matrices[:, :, 4], rows[:, 15:]


def image_files(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise DatasetError(f"image folder not found: {folder}")
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def load_llff(path: str | Path, factor: int = 8, ndc: bool = True) -> SceneDataset:
    """Load an LLFF scene folder from ``images_<factor>/`` with splits ``train`` and ``test``.

    The focal length is the full-size one divided by ``factor``. Without ``ndc``, rays are sampled
    in world space between 0.9 * min bound and max bound instead (nerf-pytorch's ``--no_ndc``).
    """
    root = Path(path)
    poses_path = root / "poses_bounds.npy"
    raw_poses, hwf, bounds = read_poses_bounds(poses_path)
    files = image_files(root / f"images_{factor}")
    if len(files) != raw_poses.shape[0]:
        raise DatasetError(f"{poses_path} has {raw_poses.shape[0]} poses but {root / f'images_{factor}'} "
                           f"has {len(files)} images")
    images = np.stack(_read_same_size(files))
    poses = np.concatenate([raw_poses[:, :, 1:2], -raw_poses[:, :, 0:1], raw_poses[:, :, 2:]], axis=2)
    scale = 1.0 / (bounds.min() * BOUND_FACTOR)
    poses[:, :, 3] *= scale
    bounds = bounds * scale
    poses = recenter(poses)
    height, width = images.shape[1:3]
    focal = float(hwf[0, 2]) / factor
    near, far = (0.0, 1.0) if ndc else (0.9 * float(bounds.min()), float(bounds.max()))
    camera = Camera(height=height, width=width, focal=focal, near=near, far=far, ndc=ndc)
    test = np.arange(len(files))[::HOLDOUT_EVERY]
    train = np.setdiff1d(np.arange(len(files)), test)
    images_t = torch.from_numpy(images)
    poses_t = torch.from_numpy(poses.astype(np.float32))
    return SceneDataset(
        name=root.name, kind="forward", camera=camera,
        images={"train": images_t[train], "test": images_t[test]},
        poses={"train": poses_t[train], "test": poses_t[test]},
        names={"train": [files[i].stem for i in train], "test": [files[i].stem for i in test]},
        source=str(root),
    )


def _read_same_size(files: list[Path]) -> list[np.ndarray]:
    """RGB float images (H, W, 3), checked to share the size of the first one."""
    images = [read_image(f)[..., :3] for f in files]
    for f, image in zip(files, images):
        if image.shape != images[0].shape:
            raise DatasetError(f"image {f} is {image.shape[:2]}, expected {images[0].shape[:2]} like {files[0]}")
    return images
