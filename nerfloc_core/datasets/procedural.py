"""The built-in procedural scene: textured solids on a plate, known exactly, in Blender conventions.

The scene (z up, origin at the bottom centre, within a radius of about 1.6) is a flat plate with
large painted discs, a checkerboard cube, a striped pillar, a plain block and a plain sphere. The
checkerboard and stripes give sharp corners and edges (what corner detectors find); the plate,
discs, block and sphere give broad flat regions (what stable-region detectors find).

Density is ``SIGMA_MAX * sigmoid(-sdf / EDGE)`` of the union's signed distance; colour is the
texture of the nearest solid. :class:`ProceduralField` is this exact function, and the dataset's
images are volume renderings of it with ``IMAGE_PTS`` samples per ray, so a field rendered with
fewer samples differs from the images only by its quadrature. Everything is deterministic.

The forward-facing variant (``load_procedural(forward=True)``, dataset name
``procedural_forward``) sees the same solids, in front of a backdrop wall, from a grid of cameras
that share one orientation, in LLFF conventions: poses in the cameras' average frame, scaled by
``1 / (0.75 * nearest depth)``, rendered in NDC; its exact field takes NDC points.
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
from nerfloc_core.renderer import render_image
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


def forward_frame() -> tuple[np.ndarray, float]:
    """(world_from_frame (4, 4), scale) of the forward-facing variant, the LLFF way.

    The frame is the cameras' common pose (looking at the scene from ``FORWARD_VIEW``); positions
    in it are multiplied by ``scale = 1 / (0.75 * nearest scene depth)`` as LLFF loaders do.
    """
    direction = np.asarray(FORWARD_VIEW["direction"]) / np.linalg.norm(FORWARD_VIEW["direction"])
    world_from_frame = look_at(FORWARD_VIEW["distance"] * direction)
    nearest_depth = FORWARD_VIEW["distance"] - 1.7  # the scene lies within 1.7 of the origin
    return world_from_frame, 1.0 / (0.75 * nearest_depth)


def forward_poses(seed: int = 0) -> torch.Tensor:
    """(n_views, 4, 4) poses in the forward frame: a grid of positions in the common image plane
    (seeded jitter of 5 % of the spacing), all with the frame's orientation."""
    _, scale = forward_frame()
    columns, rows = FORWARD_VIEW["grid"]
    spread_x, spread_y = FORWARD_VIEW["spread"]
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(-0.5, 0.5, columns) * spread_x, np.linspace(-0.5, 0.5, rows) * spread_y)
    offsets = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=-1)
    offsets[:, :2] += rng.uniform(-0.05, 0.05, (xs.size, 2)) * np.array([spread_x / columns, spread_y / rows])
    poses = np.tile(np.eye(4), (xs.size, 1, 1))
    poses[:, :3, 3] = offsets * scale
    return torch.tensor(poses[:FORWARD_VIEW["n_views"]], dtype=torch.float32)


@torch.no_grad()
def render_views(field: Field, camera: Camera, poses: torch.Tensor, n_pts: int = IMAGE_PTS) -> torch.Tensor:
    """(n, H, W, 3) images of ``field`` from ``poses`` (n, 4, 4)."""
    return torch.stack([render_image(field, camera, pose, n_pts) for pose in poses]).clamp(0, 1)


def procedural_camera(resolution: int) -> Camera:
    focal = 0.5 * resolution / math.tan(0.5 * CAMERA_ANGLE_X)
    return Camera(height=resolution, width=resolution, focal=focal, near=NEAR, far=FAR, white_background=True)


def load_procedural(resolution: int = 100, n_train: int = 100, n_test: int = 25, seed: int = 0,
                    splits: tuple[str, ...] = ("train", "test"), forward: bool = False) -> SceneDataset:
    """The procedural scene as a dataset, rendered in memory (about 1.3 M field points per 100x100 view).

    splits: which of ``train`` and ``test`` to render images for (localisation needs only ``test``'s);
    every split's poses are kept (the particles' range comes from the train poses).
    """
    if forward:
        return load_procedural_forward(resolution, seed, splits)
    camera = procedural_camera(resolution)
    poses = camera_poses(n_train, n_test, seed)
    field = ProceduralField()
    images = {split: render_views(field, camera, p) for split, p in poses.items() if split in splits}
    names = {split: [f"r_{i}" for i in range(p.shape[0])] for split, p in poses.items()}
    return SceneDataset(name="procedural", kind="object", camera=camera, images=images, poses=poses, names=names,
                        source="procedural")


def load_procedural_forward(resolution: int = 100, seed: int = 0,
                            splits: tuple[str, ...] = ("train", "test")) -> SceneDataset:
    """The forward-facing variant (LLFF conventions): ``resolution`` wide, 3:4 aspect, 20 views
    with every 8th held out for ``test``, rendered in NDC (near 0, far 1), no white background."""
    height = resolution * 3 // 4
    camera = Camera(height=height, width=resolution, focal=1.2 * resolution, near=0.0, far=1.0, ndc=True)
    field = ProceduralField(forward_camera=(height, resolution, camera.focal))
    poses = forward_poses(seed)
    index = np.arange(poses.shape[0])
    chosen = {"train": index[index % 8 != 0], "test": index[::8]}
    return SceneDataset(
        name="procedural_forward", kind="forward", camera=camera,
        images={split: render_views(field, camera, poses[i]) for split, i in chosen.items() if split in splits},
        poses={split: poses[i] for split, i in chosen.items()},
        names={split: [f"image{j:03d}" for j in i] for split, i in chosen.items()},
        source="procedural",
    )


def exact_field(dataset: SceneDataset) -> ProceduralField:
    """The ground-truth field of a procedural dataset (either variant), in the space it is rendered in."""
    camera = dataset.camera
    return ProceduralField(forward_camera=(camera.height, camera.width, camera.focal) if camera.ndc else None)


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


def main(argv: list[str] | None = None) -> None:
    """``python -m nerfloc_core.datasets.procedural --out DIR [--format nerfstudio]``: write the
    object-centric scene in Blender format (or nerfstudio's)."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--out", required=True, help="folder to write (transforms_{train,test}.json, train/, test/)")
    parser.add_argument("--format", choices=["blender", "nerfstudio"], default="blender",
                        help="nerfstudio: transforms.json and images/")
    parser.add_argument("--resolution", type=int, default=100)
    parser.add_argument("--n-train", type=int, default=100)
    parser.add_argument("--n-test", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    dataset = load_procedural(args.resolution, args.n_train, args.n_test, args.seed)
    if args.format == "nerfstudio":
        from nerfloc_core.datasets.nerfstudio import write_nerfstudio

        print(f"wrote {write_nerfstudio(dataset, args.out)}")
    else:
        print(f"wrote {write_blender(dataset, args.out)}")


if __name__ == "__main__":
    main()
