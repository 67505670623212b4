"""The built-in procedural datasets: views of the exact scene of :mod:`nerfloc_core.fields.procedural`.

The scene's checkerboard and stripes give sharp corners and edges (what corner detectors find);
its plate, discs, block and sphere give broad flat regions (what stable-region detectors find).
The dataset's images are volume renderings of :class:`ProceduralField` with ``IMAGE_PTS`` samples
per ray, so a field rendered with fewer samples differs from the images only by its quadrature.
Everything is deterministic.

The forward-facing variant (``load_procedural(forward=True)``, dataset name
``procedural_forward``) sees the same solids, in front of a backdrop wall, from a grid of cameras
that share one orientation, in LLFF conventions: poses in the cameras' average frame, scaled by
``1 / (0.75 * nearest depth)``, rendered in NDC; its exact field takes NDC points.
"""

from __future__ import annotations

import hashlib
import inspect
import io
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from nerfloc_core.datasets.blender import FAR, NEAR
from nerfloc_core.datasets.images import write_image
from nerfloc_core.fields.base import Field
from nerfloc_core.fields.procedural import FORWARD_VIEW, ProceduralField, forward_frame, look_at
from nerfloc_core.render.renderer import render_image
from nerfloc_core.scene import Camera, SceneDataset

IMAGE_PTS = 128  # samples per ray when the dataset's images are rendered
CAMERA_ANGLE_X = 0.6911112070083618  # the Blender scenes' field of view
CAMERA_RADIUS = 4.0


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


LOAD_SIGNATURE = inspect.signature(load_procedural)


def rendering_name(forward: bool = False, **options) -> str:
    """The name of a rendering of the procedural scene with these ``load_procedural`` options in a
    cache, the same for a launch's and the one-trial command's: a hash of the options (defaults
    filled in) and of the scene's code, so that other code renders again. A file
    ``procedural-views-<hash>.pt`` holding every split, or, where no train images are asked for
    (:func:`renders_lazily`), a folder ``procedural-views-<hash>`` of one file per test view."""
    bound = LOAD_SIGNATURE.bind(forward=forward, **options)
    bound.apply_defaults()
    settings = {k: list(v) if isinstance(v, tuple) else v for k, v in bound.arguments.items()}
    code = b"".join(Path(m.__file__).read_bytes() for m in (sys.modules[__name__], sys.modules[ProceduralField.__module__]))
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode() + code).hexdigest()[:16]
    return f"procedural-views-{digest}" + ("" if renders_lazily(**options) else ".pt")


def renders_lazily(**options) -> bool:
    """Whether a cached rendering with these options renders its test views one at a time, the
    first time each is used: when no train images are asked for (localisation with the exact
    field reads a few test views, and the train split's poses only)."""
    return "train" not in options.get("splits", ("train", "test"))


def rendering_to_bytes(dataset: SceneDataset) -> bytes:
    """A rendered dataset as bytes (``torch.save`` of its tensors and camera); read by rendering_from_bytes."""
    buffer = io.BytesIO()
    torch.save({**{k: getattr(dataset, k) for k in ("name", "kind", "images", "poses", "names", "source")},
                "camera": asdict(dataset.camera)}, buffer)
    return buffer.getvalue()


def rendering_from_bytes(data: bytes) -> SceneDataset:
    saved = torch.load(io.BytesIO(data), weights_only=True)
    return SceneDataset(**{**saved, "camera": Camera(**saved["camera"])})


class LocalFiles:
    """Whole files in a local folder, written atomically (a temporary file renamed into place), so
    that concurrent writers of the same file leave one complete copy. ``orchestrator.runner``'s
    read_bytes, write_bytes and exists do the same for paths and URIs."""

    @staticmethod
    def read(path: str) -> bytes:
        return Path(path).read_bytes()

    @staticmethod
    def exists(path: str) -> bool:
        return Path(path).is_file()

    @staticmethod
    def write(path: str, data: bytes) -> None:
        import os
        import tempfile

        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=target.parent, prefix=f".{target.name}.", delete=False) as tmp:
            tmp.write(data)
        os.replace(tmp.name, target)


class LazyViews:
    """A split's images, (n, H, W, 3), each view rendered the first time it is indexed and then
    kept: in memory, and as ``<location>/<split>-<i>.pt`` through ``files`` (read there when another
    command or worker rendered it first). The same pixels as the split rendered at once. Indexing
    takes one view number; ``shape`` and ``len`` need no rendering."""

    def __init__(self, field: Field, camera: Camera, poses: torch.Tensor, location: str, split: str = "test",
                 files=LocalFiles):
        self.field, self.camera, self.poses, self.files = field, camera, poses, files
        self.location, self.split = location.rstrip("/"), split
        self.shape = torch.Size([poses.shape[0], camera.height, camera.width, 3])
        self.views: dict[int, torch.Tensor] = {}

    def __len__(self) -> int:
        return self.shape[0]

    def path(self, view: int) -> str:
        return f"{self.location}/{self.split}-{view}.pt"

    def __getitem__(self, view) -> torch.Tensor:
        if not isinstance(view, int) or not -len(self) <= view < len(self):
            raise IndexError(f"the {self.split} views of a lazily rendered procedural dataset are indexed by one view "
                             f"number in 0..{len(self) - 1}, got {view!r}")
        view %= len(self)
        if view not in self.views:
            self.views[view] = self.load(view)
        return self.views[view]

    def load(self, view: int) -> torch.Tensor:
        path = self.path(view)
        if self.files.exists(path):
            return torch.load(io.BytesIO(self.files.read(path)), weights_only=True)
        image = render_views(self.field, self.camera, self.poses[view:view + 1])[0]
        buffer = io.BytesIO()
        torch.save(image, buffer)
        self.files.write(path, buffer.getvalue())
        return image


def lazy_rendering(location: str, forward: bool = False, files=LocalFiles, **options) -> SceneDataset:
    """``load_procedural(forward, **options)`` without train images, its test views rendered on
    first use into ``location`` (:class:`LazyViews`)."""
    options = {**options, "splits": ()}
    dataset = load_procedural(forward=forward, **options)
    dataset.images["test"] = LazyViews(exact_field(dataset), dataset.camera, dataset.poses["test"], location,
                                       files=files)
    return dataset


def cached_rendering(folder: str | Path, forward: bool = False, files=LocalFiles, **options) -> SceneDataset:
    """``load_procedural(forward, **options)`` kept in ``folder/rendering_name(...)`` for the next
    command or launch: lazily, one test view at a time (:func:`renders_lazily`), or else read from
    there when it is there, else rendered whole and written there (atomically)."""
    path = f"{str(folder).rstrip('/')}/{rendering_name(forward, **options)}"
    if renders_lazily(**options):
        return lazy_rendering(path, forward, files, **options)
    if files.exists(path):
        return rendering_from_bytes(files.read(path))
    dataset = load_procedural(forward=forward, **options)
    files.write(path, rendering_to_bytes(dataset))
    return dataset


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
