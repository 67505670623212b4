"""Reading and writing image files (and a dataset's JSON files), with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


MAX_IMAGE_PIXELS = 64_000_000  # decoded as float32 RGBA that is about 1.8 GB: larger files are refused unread


class DatasetError(ValueError):
    """A dataset file is missing, corrupt, or inconsistent with the others; the message names it."""


def read_json(path: Path, what: str = "transforms file"):
    """The parsed JSON file at ``path``; DatasetError naming it when it is missing or corrupt."""
    if not path.is_file():
        raise DatasetError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DatasetError(f"corrupt {what} {path}: {error}") from error


def read_image(path: Path) -> np.ndarray:
    """An 8- or 16-bit PNG/JPEG as float32 (height, width, channels) in [0, 1], RGB(A) order."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"image file not found: {path}")
    check_pixels(path)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DatasetError(f"cannot decode image file: {path}")
    scale = np.iinfo(image.dtype).max if np.issubdtype(image.dtype, np.integer) else 1.0
    image = image.astype(np.float32) / scale
    if image.ndim == 2:
        image = image[..., None].repeat(3, axis=-1)
    elif image.shape[-1] == 3:
        image = image[..., ::-1]
    elif image.shape[-1] == 4:
        image = image[..., [2, 1, 0, 3]]
    return np.ascontiguousarray(image)


def check_pixels(path: Path) -> None:
    """DatasetError where the image's header says it has more than MAX_IMAGE_PIXELS pixels (read
    from the header alone, nothing decoded; a header Pillow cannot read is left to the decoder)."""
    from PIL import Image  # matplotlib's dependency

    try:
        with Image.open(path) as header:
            width, height = header.size
    except Image.DecompressionBombError as error:  # Pillow's own limit, above ours
        raise DatasetError(f"image file {path} has more pixels than the limit {MAX_IMAGE_PIXELS:,} ({error}): "
                           "downscale it first") from None
    except (OSError, ValueError):
        return
    if width * height > MAX_IMAGE_PIXELS:
        raise DatasetError(f"image file {path} is {width}x{height} = {width * height:,} pixels, more than the limit "
                           f"{MAX_IMAGE_PIXELS:,}: downscale it first")


def composite_on_white(image: np.ndarray) -> np.ndarray:
    """(H, W, 4) straight-alpha RGBA -> (H, W, 3) RGB over a white background; RGB passes through."""
    if image.shape[-1] == 3:
        return image
    rgb, alpha = image[..., :3], image[..., 3:]
    return rgb * alpha + (1.0 - alpha)


def write_image(path: Path, rgb: np.ndarray) -> None:
    """Write (H, W, 3) or (H, W, 4) floats in [0, 1] as an 8-bit PNG (RGB(A) order)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.clip(np.round(np.asarray(rgb, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
    order = [2, 1, 0, 3] if image.shape[-1] == 4 else [2, 1, 0]
    if not cv2.imwrite(str(path), image[..., order]):
        raise DatasetError(f"cannot write image file: {path}")
