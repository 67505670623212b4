"""nerfstudio data: one ``transforms.json`` with camera intrinsics, poses and image paths.

The file holds ``frames``, each with a ``file_path`` (relative to the file) and a 4x4
camera-to-world ``transform_matrix`` in OpenGL axes (x right, y up, looking down -z: nerfstudio's
convention, and this project's). The intrinsics ``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``, ``h`` are
given once at the top level or per frame (a frame's own value wins). The camera here is a centred
pinhole with square pixels (:class:`~nerfloc_core.scene.Camera`), so the loader accepts
``fl_x == fl_y`` and a principal point at the image centre (within :data:`TOLERANCE`), and no lens
distortion; anything else is refused, naming the frame and the key.

Splits: the file's ``train_filenames`` / ``test_filenames`` lists where it has them, else every
``test_every``-th frame (in ``file_path`` order, from the first) is a test view. Object-centric
scenes only (no NDC); near and far planes are options (nerfstudio's files have none).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from nerfloc_core.datasets.blender import FAR, NEAR, frame_pose
from nerfloc_core.datasets.images import DatasetError, composite_on_white, read_image, read_json, write_image
from nerfloc_core.scene import Camera, SceneDataset

TRANSFORMS = "transforms.json"
INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
DISTORTION = ("k1", "k2", "k3", "k4", "p1", "p2")
TOLERANCE = 0.005  # relative (focals) and in pixels / image size (principal point)


def read_meta(path: Path) -> dict:
    """The parsed ``transforms.json``, checked for a non-empty ``frames`` list."""
    meta = read_json(path)
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or not meta["frames"]:
        raise DatasetError(f"transforms file {path} needs a non-empty 'frames' list")
    return meta


def frame_intrinsics(meta: dict, frame: dict, where: str) -> dict[str, float]:
    """``fl_x, fl_y, cx, cy, w, h`` of a frame (its own, else the file's), checked to be a
    centred square-pixel pinhole without distortion."""
    values = {}
    for key in INTRINSICS + DISTORTION:
        value = frame.get(key, meta.get(key, 0.0 if key in DISTORTION else None))
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise DatasetError(f"{where}: intrinsic {key!r} is {'missing' if value is None else repr(value)}")
        values[key] = float(value)
    if any(values[k] != 0.0 for k in DISTORTION):
        raise DatasetError(f"{where}: lens distortion ({', '.join(k for k in DISTORTION if values[k])}) is not "
                           "supported: undistort the images first")
    if values["w"] <= 0 or values["h"] <= 0 or values["fl_x"] <= 0:
        raise DatasetError(f"{where}: w, h and fl_x must be positive")
    if abs(values["fl_y"] / values["fl_x"] - 1.0) > TOLERANCE:
        raise DatasetError(f"{where}: fl_x {values['fl_x']} and fl_y {values['fl_y']} differ: only square pixels "
                           "are supported")
    for centre, size in (("cx", "w"), ("cy", "h")):
        if abs(values[centre] - 0.5 * values[size]) > max(1.0, TOLERANCE * values[size]):
            raise DatasetError(f"{where}: {centre} {values[centre]} is not the image centre ({size} / 2 = "
                               f"{0.5 * values[size]}): only centred principal points are supported")
    return values


def split_indices(meta: dict, paths: list[str], test_every: int, where: Path) -> dict[str, list[int]]:
    """Frame indices of the train and test splits: the file's lists, else every ``test_every``-th frame."""
    if "train_filenames" in meta or "test_filenames" in meta:
        names = {split: set(meta.get(f"{split}_filenames", [])) for split in ("train", "test")}
        chosen = {split: [i for i, p in enumerate(paths) if p in names[split]] for split in names}
    else:
        order = sorted(range(len(paths)), key=paths.__getitem__)
        chosen = {"train": [i for k, i in enumerate(order) if k % test_every], "test": order[::test_every]}
    empty = [split for split, indices in chosen.items() if not indices]
    if empty:
        raise DatasetError(f"{where}: no {' or '.join(empty)} frames (train_filenames / test_filenames, or more "
                           f"frames than test_every = {test_every})")
    return chosen


def load_nerfstudio(path: str | Path, test_every: int = 8, near: float = NEAR, far: float = FAR,
                    white_background: bool = True) -> SceneDataset:
    """Load a nerfstudio scene folder (``<path>/transforms.json``) as an object-centric dataset.

    Images (RGBA composited on white where ``white_background``) are read at their size, which
    must be every frame's ``w`` x ``h``; the focal is ``fl_x``. Returns a SceneDataset with
    ``train`` and ``test`` splits, images ``(n, H, W, 3)`` and poses ``(n, 4, 4)``.
    """
    transforms = Path(path) / TRANSFORMS
    meta = read_meta(transforms)
    frames = meta["frames"]
    where = [f"{transforms}, frame {i} ({frame.get('file_path')!r})" if isinstance(frame, dict) else
             f"{transforms}, frame {i}" for i, frame in enumerate(frames)]
    for frame, place in zip(frames, where):
        if not isinstance(frame, dict) or not isinstance(frame.get("file_path"), str):
            raise DatasetError(f"{place}: a frame needs a 'file_path' string")
    intrinsics = [frame_intrinsics(meta, frame, place) for frame, place in zip(frames, where)]
    if len({(k["w"], k["h"], round(k["fl_x"], 3)) for k in intrinsics}) > 1:
        raise DatasetError(f"{transforms}: frames have different image sizes or focals: one camera is supported")
    poses = np.stack([frame_pose(frame, place) for frame, place in zip(frames, where)])
    chosen = split_indices(meta, [frame["file_path"] for frame in frames], test_every, transforms)
    width, height = int(intrinsics[0]["w"]), int(intrinsics[0]["h"])
    images = {split: torch.from_numpy(np.stack([frame_image(transforms.parent, frames[i], where[i], (height, width),
                                                            white_background) for i in indices]))
              for split, indices in chosen.items()}
    camera = Camera(height=height, width=width, focal=intrinsics[0]["fl_x"], near=near, far=far,
                    white_background=white_background)
    return SceneDataset(name=Path(path).name, kind="object", camera=camera, images=images,
                        poses={split: torch.from_numpy(poses[indices]) for split, indices in chosen.items()},
                        names={split: [Path(frames[i]["file_path"]).stem for i in indices]
                               for split, indices in chosen.items()},
                        source=str(path))


def frame_image(root: Path, frame: dict, where: str, shape: tuple[int, int], white_background: bool) -> np.ndarray:
    """A frame's image (H, W, 3) in [0, 1], checked to be ``shape`` (H, W)."""
    image = read_image(root / frame["file_path"])
    image = composite_on_white(image) if white_background else image[..., :3]
    if image.shape[:2] != shape:
        raise DatasetError(f"{where}: image is {image.shape[1]}x{image.shape[0]}, the intrinsics say "
                           f"{shape[1]}x{shape[0]}")
    return image


def write_nerfstudio(dataset: SceneDataset, out_dir: str | Path, per_frame_intrinsics: bool = False) -> Path:
    """Write a dataset's train and test splits as a nerfstudio folder (``transforms.json`` and
    ``images/<split>_<name>.png``, the split lists named); intrinsics shared at the top level, or
    repeated in every frame. Returns the folder."""
    out, camera = Path(out_dir), dataset.camera
    intrinsics = {"fl_x": camera.focal, "fl_y": camera.focal, "cx": camera.cx, "cy": camera.cy,
                  "w": camera.width, "h": camera.height}
    frames, lists = [], {}
    for split in ("train", "test"):
        lists[f"{split}_filenames"] = []
        for name, image, pose in zip(dataset.names[split], dataset.images[split], dataset.poses[split]):
            file_path = f"images/{split}_{name}.png"
            write_image(out / file_path, image.numpy())
            frames.append({"file_path": file_path, "transform_matrix": pose.tolist(),
                           **(intrinsics if per_frame_intrinsics else {})})
            lists[f"{split}_filenames"].append(file_path)
    meta = {"camera_model": "OPENCV", **({} if per_frame_intrinsics else intrinsics), "frames": frames, **lists}
    (out / TRANSFORMS).write_text(json.dumps(meta, indent=2))
    return out
