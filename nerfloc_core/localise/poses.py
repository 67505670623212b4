"""Pose particles: nerf-pytorch's spherical parametrisation, its range over a dataset, SE(3) noise.

Rotations (rotation vectors, matrices, angles) are ``scipy.spatial.transform.Rotation``'s.

Object-centric particles are ``(theta, phi, r)`` in degrees and scene units, mapped to
camera-to-world poses by :func:`pose_spherical` exactly as nerf-pytorch's ``pose_spherical``:
the camera sits at ``r * (sin(theta) cos(phi), cos(theta) cos(phi), -sin(phi))`` (so ``phi`` is
minus the elevation), looks at the origin, and has no roll (its x axis is horizontal). Blender
scenes' cameras (``Track To`` the origin) and the procedural scene's are of this form.

All functions work on numpy float64 arrays; poses are ``(..., 4, 4)`` camera-to-world, OpenGL axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

# Azimuths of the training views leaving no gap wider than this are taken to cover the full circle.
FULL_CIRCLE_GAP_DEG = 45.0
# The nerf-pytorch axis swap applied last in pose_spherical.
BLENDER_AXES = np.array([[-1.0, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


def wrap_degrees(angle: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped to [-180, 180)."""
    return (np.asarray(angle) + 180.0) % 360.0 - 180.0


def pose_spherical(theta, phi, radius) -> np.ndarray:
    """nerf-pytorch's ``pose_spherical`` for arrays: ``(...,)`` each, degrees -> ``(..., 4, 4)``.

    ``c2w = BLENDER_AXES @ rot_theta(theta) @ rot_phi(phi) @ trans_t(radius)``.
    """
    theta, phi, radius = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (theta, phi, radius)))
    th, ph = np.radians(theta), np.radians(phi)
    ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
    zero, one = np.zeros_like(th), np.ones_like(th)
    # rot_theta(theta) @ rot_phi(phi) @ trans_t(radius), written out.
    local = np.stack([
        np.stack([ct, -st * sp, -st * cp, -st * cp * radius], -1),
        np.stack([zero, cp, -sp, -sp * radius], -1),
        np.stack([st, ct * sp, ct * cp, ct * cp * radius], -1),
        np.stack([zero, zero, zero, one], -1),
    ], -2)
    return BLENDER_AXES @ local


def spherical_from_pose(poses: np.ndarray) -> np.ndarray:
    """The ``(theta, phi, r)`` of the camera positions of ``poses`` (..., 4, 4): ``(..., 3)``.

    Inverse of :func:`pose_spherical` for poses of that form (position only; orientation is
    implied by looking at the origin without roll).
    """
    x, y, z = np.moveaxis(np.asarray(poses, dtype=np.float64)[..., :3, 3], -1, 0)
    r = np.sqrt(x * x + y * y + z * z)
    theta = np.degrees(np.arctan2(x, y))
    phi = -np.degrees(np.arcsin(np.clip(z / r, -1.0, 1.0)))
    return np.stack([theta, phi, r], -1)


@dataclass(frozen=True)
class SphericalRange:
    """Where initial object-centric particles are drawn: azimuth arc and (phi, r) intervals.

    theta is uniform on the arc ``[theta_start, theta_start + theta_span]`` (degrees, wrapped);
    phi and r uniform on ``[phi_min, phi_max]`` and ``[r_min, r_max]``.
    """

    theta_start: float
    theta_span: float
    phi_min: float
    phi_max: float
    r_min: float
    r_max: float

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 3) particles (theta, phi, r)."""
        theta = wrap_degrees(self.theta_start + rng.uniform(0.0, self.theta_span, n))
        phi = rng.uniform(self.phi_min, self.phi_max, n)
        r = rng.uniform(self.r_min, self.r_max, n)
        return np.stack([theta, phi, r], -1)


def spherical_range(poses: np.ndarray) -> SphericalRange:
    """The range covered by a dataset's training poses (n, 4, 4).

    phi and r: their minimum and maximum. theta: the circle minus the widest gap between
    training azimuths, or the full circle when that gap is under ``FULL_CIRCLE_GAP_DEG``.
    """
    spherical = spherical_from_pose(poses)
    theta = np.sort(spherical[:, 0] % 360.0)
    gaps = np.diff(np.concatenate([theta, theta[:1] + 360.0]))  # gap after each sorted azimuth
    widest = int(np.argmax(gaps))
    if gaps[widest] < FULL_CIRCLE_GAP_DEG:
        start, span = -180.0, 360.0
    else:
        start, span = float(theta[(widest + 1) % len(theta)]), 360.0 - float(gaps[widest])
    return SphericalRange(theta_start=float(wrap_degrees(start)), theta_span=span,
                          phi_min=float(spherical[:, 1].min()), phi_max=float(spherical[:, 1].max()),
                          r_min=float(spherical[:, 2].min()), r_max=float(spherical[:, 2].max()))


def perturb_poses(poses: np.ndarray, rotation_deg: float, translation: float, rng: np.random.Generator) -> np.ndarray:
    """Randomly perturbed copies of ``poses`` (n, 4, 4).

    Each camera turns about its own axes by a rotation vector with N(0, rotation_deg) components
    (degrees), and moves by a world-frame translation with N(0, translation) components.
    """
    poses = np.array(poses, dtype=np.float64)
    n = poses.shape[0]
    turn = Rotation.from_rotvec(rng.normal(0.0, rotation_deg, (n, 3)), degrees=True).as_matrix()
    poses[:, :3, :3] = poses[:, :3, :3] @ turn
    poses[:, :3, 3] += rng.normal(0.0, translation, (n, 3))
    return poses
