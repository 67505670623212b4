"""The procedural scene's exact radiance field: textured solids on a plate, in Blender conventions.

The scene (z up, origin at the bottom centre, within a radius of about 1.6) is a flat plate with
large painted discs, a checkerboard cube, a striped pillar, a plain block and a plain sphere.
Density is ``SIGMA_MAX * sigmoid(-sdf / EDGE)`` of the union's signed distance; colour is the
texture of the nearest solid. The forward-facing variant adds a backdrop wall and takes NDC points
of the frame :func:`forward_frame` defines. The cameras, images and writers of the procedural
datasets are in :mod:`nerfloc_core.datasets.procedural`.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from nerfloc_core.fields.base import Field

SIGMA_MAX = 200.0
EDGE = 0.01  # width of the density's soft boundary, scene units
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
# forward-facing variant only: a wall behind the scene with large two-tone squares, so every ray hits
BACKDROP = dict(centre=(0.0, 2.4, 0.0), half=(10.0, 0.2, 10.0), square=1.5,
                colours=((0.70, 0.80, 0.90), (0.55, 0.65, 0.80)))
FORWARD_VIEW = dict(direction=(0.0, -1.0, 0.35), distance=4.0, grid=(5, 4), spread=(1.2, 0.8), n_views=20)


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


def backdrop_colour(points: torch.Tensor) -> torch.Tensor:
    """(n, 3) the backdrop's large squares, in its x-z plane."""
    cells = torch.floor(points[:, [0, 2]] / BACKDROP["square"]).sum(dim=-1).remainder(2)[:, None]
    first, second = (points.new_tensor(c) for c in BACKDROP["colours"])
    return first + cells * (second - first)


def solids(points: torch.Tensor, backdrop: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distances (n, n_solids) and colours (n, n_solids, 3) of every solid at ``points`` (n, 3).

    Solids in order: plate, cube, pillar, block, sphere (and the backdrop if asked).
    """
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
    if backdrop:
        wall = box_sdf(box_local(points, BACKDROP["centre"]), BACKDROP["half"])
        distances = torch.cat([distances, wall[:, None]], dim=1)
        colours = torch.cat([colours, backdrop_colour(points)[:, None]], dim=1)
    return distances, colours


class ProceduralField(Field):
    """The procedural scene's exact density and colour (no view dependence).

    Object-centric (default): points are world coordinates. Forward-facing (``forward_camera`` =
    (height, width, focal) of the NDC camera): points are NDC coordinates of the normalised
    forward frame (see :func:`forward_frame`), mapped back to the world before evaluation.
    """

    field_type = "procedural"

    def __init__(self, forward_camera: tuple[int, int, float] | None = None):
        super().__init__()
        self.forward_camera = None if forward_camera is None else tuple(forward_camera)
        if self.forward_camera is not None:
            world_from_frame, scale = forward_frame()
            self.register_buffer("world_from_frame", torch.tensor(world_from_frame, dtype=torch.float32), persistent=False)
            self.scale = scale

    def forward(self, points: torch.Tensor, view_dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.forward_camera is not None:
            points = self.world_points(points)
        distances, colours = solids(points, backdrop=self.forward_camera is not None)
        nearest = distances.min(dim=-1)
        rgb = colours.gather(1, nearest.indices[:, None, None].expand(-1, 1, 3))[:, 0]
        sigma = SIGMA_MAX * torch.sigmoid(-nearest.values / EDGE)
        return rgb, sigma

    def world_points(self, ndc: torch.Tensor) -> torch.Tensor:
        """Invert nerf-pytorch's NDC map (near plane 1) and the forward frame: (n, 3) -> (n, 3) world."""
        height, width, focal = self.forward_camera
        z = 2.0 / (ndc[:, 2].clamp(max=1.0 - 1e-6) - 1.0)  # NDC z in [-1, 1) -> frame z in (-inf, -1]
        frame = torch.stack([-ndc[:, 0] * z * width / (2 * focal), -ndc[:, 1] * z * height / (2 * focal), z], -1)
        return frame / self.scale @ self.world_from_frame[:3, :3].T + self.world_from_frame[:3, 3]

    def config(self) -> dict:
        return {"forward_camera": None if self.forward_camera is None else list(self.forward_camera)}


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


def forward_frame() -> tuple[np.ndarray, float]:
    """(world_from_frame (4, 4), scale) of the forward-facing variant, the LLFF way.

    The frame is the cameras' common pose (looking at the scene from ``FORWARD_VIEW``); positions
    in it are multiplied by ``scale = 1 / (0.75 * nearest scene depth)`` as LLFF loaders do.
    """
    direction = np.asarray(FORWARD_VIEW["direction"]) / np.linalg.norm(FORWARD_VIEW["direction"])
    world_from_frame = look_at(FORWARD_VIEW["distance"] * direction)
    nearest_depth = FORWARD_VIEW["distance"] - 1.7  # the scene lies within 1.7 of the origin
    return world_from_frame, 1.0 / (0.75 * nearest_depth)
