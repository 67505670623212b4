"""The built-in procedural scene: textured solids on a plate, known exactly, in Blender conventions.

The scene (z up, origin at the bottom centre, within a radius of about 1.6) is a flat plate with
large painted discs, a checkerboard cube, a striped pillar, a plain block and a plain sphere. The
checkerboard and stripes give sharp corners and edges (what corner detectors find); the plate,
discs, block and sphere give broad flat regions (what stable-region detectors find).

Density is ``SIGMA_MAX * sigmoid(-sdf / EDGE)`` of the union's signed distance; colour is the
texture of the nearest solid. :class:`ProceduralField` is this exact function, and the dataset's
images are volume renderings of it with ``IMAGE_PTS`` samples per ray, so a field rendered with
fewer samples differs from the images only by its quadrature. Everything is deterministic.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from nerfloc_core.datasets.blender import FAR, NEAR
from nerfloc_core.datasets.images import write_image
from nerfloc_core.fields.base import Field
from nerfloc_core.scene import Camera, SceneDataset

SIGMA_MAX = 200.0
EDGE = 0.01  # width of the density's soft boundary, scene units
IMAGE_PTS = 128  # samples per ray when the dataset's images are rendered
CAMERA_ANGLE_X = 0.6911112070083618  # the Blender scenes' field of view
CAMERA_RADIUS = 4.0
CHECKER_PER_FACE = 4  # checkerboard squares along each edge of the cube

PLATE = dict(centre=(0.0, 0.0, 0.1), half=(1.15, 1.15, 0.1), colour=(0.86, 0.78, 0.60))
DISCS = [  # (x, y, radius, colour) painted on the plate
    (0.8, -0.05, 0.28, (0.15, 0.30, 0.75)),
    (-0.1, 0.85, 0.25, (0.80, 0.20, 0.20)),
    (-0.85, 0.1, 0.26, (0.95, 0.85, 0.25)),
]
CUBE = dict(centre=(-0.45, -0.5, 0.6), half=(0.4, 0.4, 0.4), yaw=0.45,
            colours=((0.08, 0.08, 0.10), (0.95, 0.95, 0.92)))
PILLAR = dict(centre=(0.55, 0.55, 0.75), half=(0.18, 0.18, 0.55), yaw=-0.3, stripes=8,
              colours=((0.95, 0.50, 0.10), (0.10, 0.35, 0.20)))
BLOCK = dict(centre=(0.55, -0.75, 0.4), half=(0.35, 0.25, 0.2), yaw=0.2, colour=(0.25, 0.65, 0.35))
SPHERE = dict(centre=(-0.55, 0.45, 0.55), radius=0.35, colour=(0.55, 0.30, 0.70))


def box_local(points: torch.Tensor, centre, yaw: float = 0.0) -> torch.Tensor:
    """(n, 3) world points -> box-local coordinates (box rotated by ``yaw`` about z)."""
    p = points - points.new_tensor(centre)
    c, s = math.cos(yaw), math.sin(yaw)
    return torch.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]], dim=-1)


def box_sdf(local: torch.Tensor, half) -> torch.Tensor:
    """Signed distance (n,) to an axis-aligned box of half-sizes ``half`` centred at 0."""
    q = local.abs() - local.new_tensor(half)
    return q.clamp(min=0).norm(dim=-1) + q.max(dim=-1).values.clamp(max=0)


def checker_colour(local: torch.Tensor, half, colours) -> torch.Tensor:
    """(n, 3) checkerboard on each face, from the two coordinates tangent to the nearest face."""
    u = local / local.new_tensor(half)  # in [-1, 1] inside the box
    face_axis = u.abs().argmax(dim=-1, keepdim=True)
    cells = torch.floor((u.clamp(-1, 1) + 1) * 0.5 * CHECKER_PER_FACE).clamp(max=CHECKER_PER_FACE - 1)
    parity = cells.scatter(-1, face_axis, 0.0).sum(dim=-1).remainder(2)[:, None]
    dark, light = (local.new_tensor(c) for c in colours)
    return dark + parity * (light - dark)


def stripe_colour(points: torch.Tensor, bottom: float, height: float, stripes: int, colours) -> torch.Tensor:
    """(n, 3) horizontal stripes: ``stripes`` equal bands between ``bottom`` and ``bottom + height``."""
    band = torch.floor((points[:, 2] - bottom) / height * stripes).remainder(2)[:, None]
    first, second = (points.new_tensor(c) for c in colours)
    return first + band * (second - first)


def plate_colour(points: torch.Tensor) -> torch.Tensor:
    """(n, 3) the plate's base colour with its painted discs."""
    colour = points.new_tensor(PLATE["colour"]).expand(points.shape[0], 3)
    for x, y, radius, disc in DISCS:
        inside = ((points[:, 0] - x) ** 2 + (points[:, 1] - y) ** 2 < radius ** 2)[:, None]
        colour = torch.where(inside, points.new_tensor(disc), colour)
    return colour


def solids(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distances (n, n_solids) and colours (n, n_solids, 3) of every solid at ``points`` (n, 3)."""
    cube = box_local(points, CUBE["centre"], CUBE["yaw"])
    pillar = box_local(points, PILLAR["centre"], PILLAR["yaw"])
    block = box_local(points, BLOCK["centre"], BLOCK["yaw"])
    pillar_bottom = PILLAR["centre"][2] - PILLAR["half"][2]
    n = points.shape[0]
    distances = torch.stack([
        box_sdf(box_local(points, PLATE["centre"]), PLATE["half"]),
        box_sdf(cube, CUBE["half"]),
        box_sdf(pillar, PILLAR["half"]),
        box_sdf(block, BLOCK["half"]),
        (points - points.new_tensor(SPHERE["centre"])).norm(dim=-1) - SPHERE["radius"],
    ], dim=-1)
    colours = torch.stack([
        plate_colour(points),
        checker_colour(cube, CUBE["half"], CUBE["colours"]),
        stripe_colour(points, pillar_bottom, 2 * PILLAR["half"][2], PILLAR["stripes"], PILLAR["colours"]),
        points.new_tensor(BLOCK["colour"]).expand(n, 3),
        points.new_tensor(SPHERE["colour"]).expand(n, 3),
    ], dim=1)
    return distances, colours


class ProceduralField(Field):
    """The procedural scene's exact density and colour (no view dependence), in world coordinates."""

    field_type = "procedural"

    def forward(self, points: torch.Tensor, view_dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        distances, colours = solids(points)
        nearest = distances.min(dim=-1)
        rgb = colours.gather(1, nearest.indices[:, None, None].expand(-1, 1, 3))[:, 0]
        sigma = SIGMA_MAX * torch.sigmoid(-nearest.values / EDGE)
        return rgb, sigma


def look_at(position: np.ndarray, target: np.ndarray = np.zeros(3), up: np.ndarray = np.array([0.0, 0.0, 1.0])):
    """(4, 4) camera-to-world, OpenGL axes, at ``position`` looking at ``target``."""
    back = position - target
    back = back / np.linalg.norm(back)
    right = np.cross(up, back)
    right = right / np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
    pose[:3, 3] = position
    return pose


def sphere_position(azimuth: float, elevation: float, radius: float = CAMERA_RADIUS) -> np.ndarray:
    return radius * np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                              math.sin(elevation)])


def camera_poses(n_train: int, n_test: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Blender-like views looking at the origin from radius 4: train at random azimuths and
    elevations in [10, 70] degrees (seeded), test on a ring at 30 degrees elevation."""
    rng = np.random.default_rng(seed)
    train = [look_at(sphere_position(a, e)) for a, e in
             zip(rng.uniform(0, 2 * math.pi, n_train), np.radians(rng.uniform(10, 70, n_train)))]
    test = [look_at(sphere_position(2 * math.pi * i / max(n_test, 1), math.radians(30))) for i in range(n_test)]
    return {split: torch.tensor(np.array(p).reshape(-1, 4, 4), dtype=torch.float32)
            for split, p in (("train", train), ("test", test))}


@torch.no_grad()
def render_views(field: Field, camera: Camera, poses: torch.Tensor, n_pts: int = IMAGE_PTS) -> torch.Tensor:
    """(n, H, W, 3) images of ``field`` from ``poses`` (n, 4, 4)."""
    from nerfloc_core.renderer import render_image

    return torch.stack([render_image(field, camera, pose, n_pts) for pose in poses]).clamp(0, 1)


def procedural_camera(resolution: int) -> Camera:
    focal = 0.5 * resolution / math.tan(0.5 * CAMERA_ANGLE_X)
    return Camera(height=resolution, width=resolution, focal=focal, near=NEAR, far=FAR, white_background=True)


def load_procedural(resolution: int = 100, n_train: int = 100, n_test: int = 25, seed: int = 0,
                    splits: tuple[str, ...] = ("train", "test"), forward: bool = False) -> SceneDataset:
    """The procedural scene as a dataset, rendered in memory (about 1.3 M field points per 100x100 view).

    splits: which of ``train`` and ``test`` to render (localisation needs only ``test``).
    """
    if forward:
        raise NotImplementedError("the forward-facing procedural variant is not built yet")
    camera = procedural_camera(resolution)
    poses = {split: p for split, p in camera_poses(n_train, n_test, seed).items() if split in splits}
    field = ProceduralField()
    images = {split: render_views(field, camera, p) for split, p in poses.items()}
    names = {split: [f"r_{i}" for i in range(p.shape[0])] for split, p in poses.items()}
    return SceneDataset(name="procedural", kind="object", camera=camera, images=images, poses=poses, names=names,
                        source="procedural")


def write_blender(dataset: SceneDataset, out_dir: str | Path) -> Path:
    """Write a dataset in Blender ``nerf_synthetic`` format (transforms jsons and PNGs); returns the folder."""
    out = Path(out_dir)
    camera_angle_x = 2.0 * math.atan(0.5 * dataset.camera.width / dataset.camera.focal)
    for split in dataset.images:
        frames = []
        for name, image, pose in zip(dataset.names[split], dataset.images[split], dataset.poses[split]):
            write_image(out / split / f"{name}.png", image.numpy())
            frames.append({"file_path": f"./{split}/{name}", "transform_matrix": pose.tolist()})
        meta = {"camera_angle_x": camera_angle_x, "frames": frames}
        (out / f"transforms_{split}.json").write_text(json.dumps(meta, indent=2))
    return out
