"""Localise your own photo: Algorithm 1 on an image of a scene whose pose nobody knows.

    nerfloc localise --checkpoint field.pt --dataset lego --image photo.png [--focal F]

The photo (any size) is centre-cropped to the field camera's aspect ratio and resized to its
width and height; its focal length is the dataset camera's (the photo is taken to have the same
field of view) or ``--focal`` (in the photo's own pixels), scaled by the resize. Forward-facing
scenes are rendered in NDC, whose mapping is fixed by the dataset camera, so there the focal must
be the dataset's. The trial then runs as any other (:func:`~nerfloc_core.localise.run_trial`),
on a dataset whose only test view is the photo, at an unknown (NaN) pose: the per-iteration errors
are NaN and only the particles and their weights count.

What comes out (:class:`PhotoEstimate`): the highest-weight particle's camera-to-world pose, in
OpenGL axes (x right, y up, looking down -z, as the datasets) and OpenCV axes (x right, y down,
looking down +z), its Eq. 3 weight, and the spread of the top particles about it (their Section
5.1 errors against it: a small spread is a confident estimate), plus a figure (the photo, the
render at the estimate, their absolute difference).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from nerfloc_core.datasets.images import composite_on_white, read_image
from nerfloc_core.fields.base import Field
from nerfloc_core.localise import QUERY_SPLIT, TrialConfig, TrialResult, field_device, run_trial
from nerfloc_core.localise.metrics import PoseErrors, pose_errors
from nerfloc_core.scene import Camera, SceneDataset

OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])  # camera axes: flip y and z
FOCAL_TOLERANCE = 0.01  # NDC scenes: relative difference from the dataset's focal accepted
FIGURE_PTS = 64  # samples per ray of the figure's render (the trial's few leave it blurred)


@dataclass
class PhotoEstimate:
    image: str
    pose_opengl: list  # (4, 4) camera-to-world, OpenGL camera axes
    pose_opencv: list  # (4, 4) camera-to-world, OpenCV camera axes
    weight: float  # Eq. 3 weight of the estimate at the last iteration
    spread: PoseErrors  # the top particles' Section 5.1 errors against the estimate
    n_top: int
    spread_all: PoseErrors  # every final particle's errors against the estimate: near 0 when they collapsed
    n_particles: int
    camera: dict  # the camera the photo was localised with (its resized size and focal)
    forward_passes: int

    def to_dict(self) -> dict:
        return asdict(self)


def photo_camera(camera: Camera, photo_shape: tuple[int, int], focal: float | None) -> tuple[Camera, tuple]:
    """The camera of a photo (height, width) fitted to the field's ``camera``, and the crop
    ``(top, left, height, width)`` of the photo that has the camera's aspect ratio.

    focal: the photo's, in its own pixels (None: the dataset camera's field of view).
    """
    height, width = photo_shape
    scale = min(height / camera.height, width / camera.width)  # photo pixels per camera pixel
    crop_h, crop_w = round(camera.height * scale), round(camera.width * scale)
    crop = ((height - crop_h) // 2, (width - crop_w) // 2, crop_h, crop_w)
    fitted = camera.focal if focal is None else focal / scale
    if camera.ndc and abs(fitted / camera.focal - 1.0) > FOCAL_TOLERANCE:
        raise ValueError(f"--focal {focal} is {fitted:.1f} at the field's {camera.width}x{camera.height}, but this "
                         f"forward-facing scene is rendered in NDC at focal {camera.focal:.1f}: leave --focal out")
    return replace(camera, focal=fitted), crop


def fitted_photo(path: str | Path, camera: Camera, focal: float | None) -> tuple[torch.Tensor, Camera]:
    """The photo at ``path`` as the field camera sees it: (H, W, 3) float32 in [0, 1] and its camera.

    RGBA photos are composited on white where the camera renders a white background (else their
    alpha is dropped); raises DatasetError naming the file when it is missing or unreadable.
    """
    image = read_image(Path(path))
    image = composite_on_white(image) if camera.white_background else image[..., :3]
    fitted, (top, left, height, width) = photo_camera(camera, image.shape[:2], focal)
    image = image[top:top + height, left:left + width]
    interpolation = cv2.INTER_AREA if width >= camera.width else cv2.INTER_LINEAR
    image = cv2.resize(np.ascontiguousarray(image), (camera.width, camera.height), interpolation=interpolation)
    return torch.from_numpy(np.clip(image, 0.0, 1.0).astype(np.float32)), fitted


def photo_scene(dataset: SceneDataset, image: torch.Tensor, camera: Camera, pose: torch.Tensor | None = None,
                name: str = "photo") -> SceneDataset:
    """``dataset`` (its training poses give the particles' range) with the photo (H, W, 3) as its
    only test view, at ``pose`` (4, 4) or an unknown one (NaN), seen through ``camera``."""
    pose = torch.full((4, 4), float("nan")) if pose is None else pose.float()
    return replace(dataset, camera=camera, images={QUERY_SPLIT: image[None]},
                   poses={"train": dataset.poses["train"], QUERY_SPLIT: pose[None]},
                   names={QUERY_SPLIT: [name]})


def estimate(result: TrialResult, image: str, dataset: SceneDataset) -> PhotoEstimate:
    """The photo's pose estimate from a trial's last-iteration top particles."""
    top, final = np.array(result.top_poses), np.array(result.final_poses)
    camera = dataset.camera
    return PhotoEstimate(image=image, pose_opengl=top[0].tolist(), pose_opencv=(top[0] @ OPENGL_TO_OPENCV).tolist(),
                         weight=result.top_weights[0], spread=pose_errors(top[0], top, dataset.max_distance),
                         n_top=len(top), spread_all=pose_errors(top[0], final, dataset.max_distance),
                         n_particles=len(final), forward_passes=result.forward_passes,
                         camera={"height": camera.height, "width": camera.width, "focal": camera.focal})


def localise_photo(config: TrialConfig, field: Field, dataset: SceneDataset, image: str | Path,
                   focal: float | None = None, device=None) -> tuple[PhotoEstimate, SceneDataset]:
    """Run Algorithm 1 on a photo; returns the estimate and the photo's scene (for the figure)."""
    photo, camera = fitted_photo(image, dataset.camera, focal)
    scene = photo_scene(dataset, photo, camera)
    result = run_trial(config.model_copy(update={"query_view": 0}), field, scene, device=device)
    return estimate(result, str(image), scene), scene


def summary(found: PhotoEstimate) -> str:
    rows = lambda pose: "\n".join("  [" + ", ".join(f"{v: .5f}" for v in row) + "]" for row in pose)  # noqa: E731
    s, a = found.spread, found.spread_all
    return "\n".join([
        f"{found.image}: estimated camera-to-world pose (OpenGL axes: x right, y up, looking down -z)",
        rows(found.pose_opengl),
        "the same in OpenCV axes (x right, y down, looking down +z)",
        rows(found.pose_opencv),
        f"weight {found.weight:.4g}; forward passes {found.forward_passes:,}",
        f"spread of the top {found.n_top} about it: {s.error_pct:.3g}% "
        f"(TE {s.translation_error_pct:.3g}%, {s.rotation_error_deg:.3g} deg); of all {found.n_particles} final "
        f"particles: {a.error_pct:.3g}% (TE {a.translation_error_pct:.3g}%, {a.rotation_error_deg:.3g} deg)"
        + ("; the particles collapsed onto one pose: the spread says nothing of the error"
           if a.error_pct < COLLAPSED_PCT else ""),
    ])


COLLAPSED_PCT, LOW_PSNR_DB = 0.01, 20.0


def psnr_warning(metadata: dict, n_pts: int) -> str | None:
    """A warning when the field's recorded test PSNR (at the trial's samples per ray where it was
    measured, else the best recorded) is below LOW_PSNR_DB; None when it is fine or not recorded."""
    recorded = metadata.get("test_psnr") or {}
    if not recorded:
        return None
    name = f"n_pts_{n_pts}" if f"n_pts_{n_pts}" in recorded else max(recorded, key=recorded.get)
    if recorded[name] >= LOW_PSNR_DB:
        return None
    return (f"warning: the field's recorded test PSNR is {recorded[name]:.2f} dB ({name}), below {LOW_PSNR_DB:g} dB: "
            "renders this far from the scene make the pose estimate unreliable, whatever its spread")


@torch.no_grad()
def save_photo_figure(found: PhotoEstimate, field: Field, scene: SceneDataset, n_pts: int, path: str | Path) -> None:
    """The photo as localised, the render at the estimate (at least FIGURE_PTS samples per ray)
    and their absolute difference, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nerfloc_core.render.renderer import render_image

    observed = scene.images[QUERY_SPLIT][0].numpy()
    pose = torch.tensor(found.pose_opengl, dtype=torch.float32, device=field_device(field))
    rendered = render_image(field, scene.camera, pose, max(n_pts, FIGURE_PTS)).clamp(0, 1).cpu().numpy()
    difference = np.abs(observed - rendered).mean(-1)
    figure, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for axis, picture, title in [(axes[0], observed, f"photo ({scene.camera.width}x{scene.camera.height})"),
                                 (axes[1], rendered, f"render at the estimate (weight {found.weight:.3g})"),
                                 (axes[2], difference, "|photo - render|, mean over RGB")]:
        axis.imshow(picture, **({"cmap": "magma", "vmin": 0, "vmax": 1} if picture.ndim == 2 else {}))
        axis.set_title(title)
        axis.axis("off")
    figure.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
