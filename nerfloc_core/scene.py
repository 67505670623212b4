"""The one data type every dataset loader returns, and the camera it is seen through."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import torch

SceneKind = Literal["object", "forward"]

# Section 5.1 of the paper: errors are percentages of the dataset's maximum distance.
MAX_DISTANCE = {"object": 12.0, "forward": 2.0}


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with square pixels, and how rays through it are rendered.

    Pixel (row, col) looks along ``[(col - cx) / focal, -(row - cy) / focal, -1]`` in camera
    axes (OpenGL: x right, y up, looking down -z), with ``cx = width / 2``, ``cy = height / 2``
    and integer pixel coordinates, exactly as nerf-pytorch's ``get_rays``.
    """

    height: int
    width: int
    focal: float
    near: float
    far: float
    ndc: bool = False  # forward-facing scenes: rays are mapped to NDC before sampling
    white_background: bool = False

    @property
    def cx(self) -> float:
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        return 0.5 * self.height


@dataclass
class SceneDataset:
    """Images and camera-to-world poses of one scene, per split.

    images[split]: (n_images, height, width, 3) float32 in [0, 1] (RGBA already composited on
    white where the format has alpha). poses[split]: (n_images, 4, 4) float32 camera-to-world,
    OpenGL axes. names[split]: the image file stems, in the same order.
    """

    name: str
    kind: SceneKind
    camera: Camera
    images: dict[str, torch.Tensor]
    poses: dict[str, torch.Tensor]
    names: dict[str, list[str]] = field(default_factory=dict)
    source: str = ""  # where it was loaded from (a path, or "procedural")

    @property
    def max_distance(self) -> float:
        return MAX_DISTANCE[self.kind]

    def split(self, split: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(images (n, H, W, 3), poses (n, 4, 4)) of a split, with a clear error if absent."""
        if split not in self.images:
            raise KeyError(f"dataset {self.name!r} has no split {split!r}; it has {sorted(self.images)}")
        return self.images[split], self.poses[split]
