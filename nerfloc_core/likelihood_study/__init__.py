"""The paper's likelihood figure: how each sampler's likelihood falls off as the pose turns away.

For one test view and each sampler, the sampler's first draw of pixels (1000 on a 100x100 image by
default) is rendered from the ground-truth pose turned by each angle about the camera's own x axis
(optionally y and z too), and the likelihood ``w = exp(-e_ave / sigma_e)`` (Eq. 2, 3) is recorded.
Corner samplers (ORB) should cut off more sharply than stable-region ones (MSER).

Command line (:mod:`nerfloc_core.cli.likelihood_study`)::

    nerfloc likelihood-study --dataset procedural --field procedural --out out/likelihood
    nerfloc likelihood-study --data-root DATA --dataset lego --checkpoint field.pt --out ...

writes ``likelihood.csv`` (sampler, axis, angle_deg, error, likelihood, n_pixels) and ``likelihood.png``.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.spatial.transform import Rotation

from nerfloc_core.fields.base import Field
from nerfloc_core.localise.likelihood import average_error, weights
from nerfloc_core.localise import QUERY_SPLIT, field_device
from nerfloc_core.render.renderer import render_pixels
from nerfloc_core.localise.samplers import make_sampler
from nerfloc_core.scene import SceneDataset

AXES = {"x": 0, "y": 1, "z": 2}
COLUMNS = ("sampler", "axis", "angle_deg", "error", "likelihood", "n_pixels")


def turned_poses(pose: np.ndarray, axis: str, angles_deg: np.ndarray) -> np.ndarray:
    """``pose`` (4, 4) turned about its own ``axis`` by each angle: (n_angles, 4, 4)."""
    rotvecs = np.zeros((len(angles_deg), 3))
    rotvecs[:, AXES[axis]] = np.radians(angles_deg)
    poses = np.repeat(pose[None].astype(np.float64), len(angles_deg), axis=0)
    poses[:, :3, :3] = poses[:, :3, :3] @ Rotation.from_rotvec(rotvecs).as_matrix()
    return poses


def at_width(dataset: SceneDataset, width: int) -> SceneDataset:
    """The dataset with its test images area-resized to ``width`` (aspect kept) and the focal scaled."""
    camera = dataset.camera
    if camera.width == width:
        return dataset
    height = round(camera.height * width / camera.width)
    images = torch.from_numpy(np.stack([cv2.resize(image.numpy(), (width, height), interpolation=cv2.INTER_AREA)
                                        for image in dataset.split(QUERY_SPLIT)[0]]))
    return replace(dataset, camera=replace(camera, width=width, height=height, focal=camera.focal * width / camera.width),
                   images={**dataset.images, QUERY_SPLIT: images})


@torch.no_grad()
def likelihood_curves(field: Field, dataset: SceneDataset, query_view: int, samplers: list[str], n_pixels: int,
                      n_pts: int, angles_deg: np.ndarray, axes: list[str], sigma_e: float = 2.0,
                      colour_scale: float = 255.0, seed: int = 0) -> tuple[list[dict], dict[str, np.ndarray]]:
    """Rows (one per sampler, axis and angle) and each sampler's pixels (k, 2)."""
    images, poses = dataset.split(QUERY_SPLIT)
    image, pose = images[query_view], poses[query_view].double().numpy()
    image_u8 = (image.clamp(0, 1) * 255).round().to(torch.uint8).numpy()
    device = field_device(field)
    rows, chosen = [], {}
    for sampler in samplers:
        pixels = make_sampler(sampler, image_u8, n_pixels, np.random.default_rng(seed))()
        chosen[sampler] = pixels
        observed = image[pixels[:, 0], pixels[:, 1]]
        for axis in axes:
            turned = torch.as_tensor(turned_poses(pose, axis, angles_deg), dtype=torch.float32, device=device)
            rgb = render_pixels(field, dataset.camera, turned, torch.as_tensor(pixels, device=device), n_pts).rgb.cpu()
            errors = average_error(rgb, observed, colour_scale)
            for angle, error, w in zip(angles_deg, errors.tolist(), weights(errors, sigma_e).tolist()):
                rows.append(dict(sampler=sampler, axis=axis, angle_deg=float(angle), error=error, likelihood=w,
                                 n_pixels=len(pixels)))
    return rows, chosen


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def plot(rows: list[dict], image: np.ndarray, pixels: dict[str, np.ndarray], path: Path) -> None:
    """Top: each sampler's pixels on the view. Below, one column per axis: the error e_ave and the
    likelihood (log scale) against the angle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samplers, axes = list(pixels), sorted({r["axis"] for r in rows}, key=list(AXES).index)
    figure = plt.figure(figsize=(max(12, 2.2 * len(samplers)), 10))
    grid = figure.add_gridspec(3, max(len(samplers), len(axes)))
    for i, sampler in enumerate(samplers):
        panel = figure.add_subplot(grid[0, i])
        panel.imshow(image)
        panel.scatter(pixels[sampler][:, 1], pixels[sampler][:, 0], s=1, c="red")
        panel.set_title(f"{sampler} ({len(pixels[sampler])})", fontsize=9)
        panel.axis("off")
    width = grid.ncols // len(axes)
    for j, axis in enumerate(axes):
        for row, key, label in [(1, "error", "error e_ave (Eq. 2)"), (2, "likelihood", "likelihood exp(-e/sigma_e)")]:
            panel = figure.add_subplot(grid[row, j * width:(j + 1) * width])
            for sampler in samplers:
                curve = [r for r in rows if r["sampler"] == sampler and r["axis"] == axis]
                panel.plot([r["angle_deg"] for r in curve], [r[key] for r in curve], label=sampler)
            panel.set(xlabel=f"rotation about the camera's {axis} axis (deg)", ylabel=label,
                      yscale="log" if key == "likelihood" else "linear")
            panel.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def error_at(curve: list[dict], angle: float) -> float:
    """Mean error of a curve's rows at +-angle (degrees)."""
    return float(np.mean([r["error"] for r in curve if abs(abs(r["angle_deg"]) - angle) < 1e-9]))
