"""Blender ``nerf_synthetic`` scenes: ``transforms_{train,val,test}.json`` plus RGBA PNGs."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import torch

from nerfloc_core.datasets.images import DatasetError, composite_on_white, read_image, read_json
from nerfloc_core.scene import Camera, SceneDataset

SPLITS = ("train", "val", "test")
REQUIRED_SPLITS = ("train", "test")  # val is read when its transforms file exists
NEAR, FAR = 2.0, 6.0


def read_transforms(path: Path) -> dict:
    """The parsed ``transforms_<split>.json``, checked for ``camera_angle_x`` and ``frames``."""
    meta = read_json(path)
    if not isinstance(meta, dict) or "camera_angle_x" not in meta or not meta.get("frames"):
        raise DatasetError(f"transforms file {path} needs 'camera_angle_x' and a non-empty 'frames' list")
    return meta


def frame_image_path(root: Path, frame: dict) -> Path:
    """``file_path`` is relative to the scene folder, usually without its ``.png`` extension."""
    path = root / frame["file_path"]
    return path if path.suffix else path.with_suffix(".png")


def frame_pose(frame: dict, where: str) -> np.ndarray:
    """A frame's (4, 4) camera-to-world ``transform_matrix``; DatasetError starting with ``where``
    (the file and the frame) when it is missing or not 4x4 numbers."""
    try:
        pose = np.asarray(frame["transform_matrix"], dtype=np.float32)
    except (KeyError, ValueError, TypeError) as error:
        raise DatasetError(f"{where}: bad or missing transform_matrix ({error})") from error
    if pose.shape != (4, 4):
        raise DatasetError(f"{where}: transform_matrix is not 4x4")
    return pose


def load_frame(root: Path, frame: dict, transforms_path: Path, downscale: int) -> tuple[np.ndarray, np.ndarray]:
    """One frame: (image (H, W, 3) composited on white, pose (4, 4) camera-to-world)."""
    pose = frame_pose(frame, f"frame {frame.get('file_path')!r} in {transforms_path}")
    image = composite_on_white(read_image(frame_image_path(root, frame)))
    if downscale > 1:
        height, width = image.shape[0] // downscale, image.shape[1] // downscale
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    return image, pose


def load_blender(path: str | Path, downscale: int = 1, splits: tuple[str, ...] | None = None) -> SceneDataset:
    """Load a Blender scene folder at any image resolution (optionally area-downscaled by an integer).

    splits: those to read; by default train and test, and val where ``transforms_val.json`` exists.

    The focal length is ``0.5 * W / tan(0.5 * camera_angle_x)`` at the loaded width; near 2, far 6,
    white background. Every image of every split must have the same size.
    """
    root = Path(path)
    if splits is None:
        splits = tuple(s for s in SPLITS if s in REQUIRED_SPLITS or (root / f"transforms_{s}.json").is_file())
    images, poses, names = {}, {}, {}
    camera_angle_x, shape = None, None
    for split in splits:
        transforms_path = root / f"transforms_{split}.json"
        meta = read_transforms(transforms_path)
        camera_angle_x = float(meta["camera_angle_x"])
        frames = [load_frame(root, frame, transforms_path, downscale) for frame in meta["frames"]]
        for frame, (image, _) in zip(meta["frames"], frames):
            shape = shape or image.shape
            if image.shape != shape:
                raise DatasetError(f"image {frame_image_path(root, frame)} is {image.shape[:2]}, expected {shape[:2]}")
        images[split] = torch.from_numpy(np.stack([image for image, _ in frames]))
        poses[split] = torch.from_numpy(np.stack([pose for _, pose in frames]))
        names[split] = [Path(frame["file_path"]).stem for frame in meta["frames"]]
    height, width = shape[:2]
    focal = 0.5 * width / math.tan(0.5 * camera_angle_x)
    camera = Camera(height=height, width=width, focal=focal, near=NEAR, far=FAR, white_background=True)
    return SceneDataset(name=root.name, kind="object", camera=camera, images=images, poses=poses, names=names,
                        source=str(root))
