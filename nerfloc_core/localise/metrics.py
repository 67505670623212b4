"""Section 5.1 pose errors (the test point [1, 1, 1], translation, viewing direction, geodesic
angle), and the image PSNR.

Every pose error compares one ground-truth pose ``(4, 4)`` with estimates ``(n, 4, 4)``
(camera-to-world, numpy) and returns the mean over the estimates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

TEST_POINT = np.array([1.0, 1.0, 1.0])


@dataclass(frozen=True)
class PoseErrors:
    error_pct: float  # test-point distance, % of the dataset's maximum distance
    translation_error_pct: float  # camera-position distance, same scale
    rotation_error_pct: float  # viewing-direction angle, % of 180 degrees
    rotation_error_deg: float  # geodesic rotation angle, degrees


def transform(poses: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(..., 4, 4) poses applied to a (3,) point -> (..., 3)."""
    return poses[..., :3, :3] @ point + poses[..., :3, 3]


def angle_deg(cosine: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def pose_errors(truth: np.ndarray, estimates: np.ndarray, max_distance: float) -> PoseErrors:
    """Mean Section 5.1 errors of ``estimates`` (n, 4, 4) against ``truth`` (4, 4).

    error: ``|T_gt p - T_i p|`` for p = [1, 1, 1]; translation: ``|t_gt - t_i|``; both as % of
    ``max_distance`` (12 for object scenes, 2 for forward-facing ones). Rotation: the angle between
    the viewing directions (camera -z axes) as % of 180 degrees, and the geodesic angle
    ``arccos((tr(R_i^T R_gt) - 1) / 2)`` in degrees, as scipy's ``Rotation.magnitude`` of the rotation
    nearest ``R_i^T R_gt`` (on float32-rounded poses it and the arccos differ by under 1e-4 degrees).
    """
    truth, estimates = np.asarray(truth, np.float64), np.asarray(estimates, np.float64)
    point_distance = np.linalg.norm(transform(estimates, TEST_POINT) - transform(truth, TEST_POINT), axis=-1)
    translation = np.linalg.norm(estimates[:, :3, 3] - truth[:3, 3], axis=-1)
    view_angle = angle_deg(estimates[:, :3, 2] @ truth[:3, 2])  # the -z axes' angle equals the z axes'
    relative = np.swapaxes(estimates[:, :3, :3], -1, -2) @ truth[:3, :3]
    geodesic = np.full(len(estimates), np.nan)  # an unknown truth (NaN, a photo's) gives NaN errors
    finite = np.isfinite(relative).all(axis=(-2, -1))
    if finite.any():
        geodesic[finite] = np.degrees(Rotation.from_matrix(relative[finite]).magnitude())
    return PoseErrors(error_pct=float(point_distance.mean() / max_distance * 100.0),
                      translation_error_pct=float(translation.mean() / max_distance * 100.0),
                      rotation_error_pct=float(view_angle.mean() / 180.0 * 100.0),
                      rotation_error_deg=float(geodesic.mean()))


def top_indices(weights: np.ndarray, n_top: int) -> np.ndarray:
    """Indices of the ``n_top`` highest weights, highest first (ties: lower index first)."""
    return np.argsort(-np.asarray(weights), kind="stable")[:n_top]


def psnr(rendered: torch.Tensor, target: torch.Tensor) -> float:
    """Peak signal-to-noise ratio in dB, ``-10 log10(mean((clamp(rendered, 0, 1) - target)^2))``, of
    colours (..., 3) in [0, 1] against a target of the same shape.

    >>> round(psnr(torch.full((2, 3), 0.5), torch.full((2, 3), 0.75)), 2)  # mse 1/16
    12.04
    """
    mse = torch.mean((rendered.clamp(0, 1) - target) ** 2)
    return float(-10.0 * torch.log10(mse))
