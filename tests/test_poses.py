import math

import numpy as np

from nerfloc_core.localise.poses import (BLENDER_AXES, perturb_poses, pose_spherical, spherical_from_pose,
                                spherical_range, wrap_degrees)


def nerf_pytorch_pose_spherical(theta, phi, radius):
    """nerf-pytorch's load_blender.pose_spherical, matrix by matrix."""
    trans_t = np.eye(4)
    trans_t[2, 3] = radius
    p, t = math.radians(phi), math.radians(theta)
    rot_phi = np.array([[1, 0, 0, 0], [0, math.cos(p), -math.sin(p), 0], [0, math.sin(p), math.cos(p), 0], [0, 0, 0, 1]])
    rot_theta = np.array([[math.cos(t), 0, -math.sin(t), 0], [0, 1, 0, 0], [math.sin(t), 0, math.cos(t), 0],
                          [0, 0, 0, 1]])
    return BLENDER_AXES @ rot_theta @ rot_phi @ trans_t


def test_pose_spherical_matches_nerf_pytorch_and_inverts():
    angles = [(37.0, -25.0, 4.2), (-170.0, -80.0, 3.0), (90.0, 10.0, 1.0)]
    poses = pose_spherical(*np.array(angles).T)
    for pose, (theta, phi, r) in zip(poses, angles):
        np.testing.assert_allclose(pose, nerf_pytorch_pose_spherical(theta, phi, r), atol=1e-12)
    np.testing.assert_allclose(spherical_from_pose(poses), angles, atol=1e-9)
    # the camera looks at the origin: its -z axis points from its position to 0
    np.testing.assert_allclose(-poses[:, :3, 2], -poses[:, :3, 3] / np.array(angles)[:, 2:], atol=1e-12)


def test_lego_poses_are_pose_spherical(data_root):
    from nerfloc_core.datasets.blender import load_blender

    poses = load_blender(data_root / "nerf_synthetic" / "lego", splits=("test",)).poses["test"].double().numpy()
    rebuilt = pose_spherical(*spherical_from_pose(poses).T)
    np.testing.assert_allclose(rebuilt, poses, atol=1e-5)


def test_spherical_range_full_circle_and_arc():
    rng = np.random.default_rng(0)
    full = pose_spherical(rng.uniform(-180, 180, 200), rng.uniform(-70, -10, 200), 4.0)
    region = spherical_range(full)
    assert (region.theta_start, region.theta_span) == (-180.0, 360.0)
    assert -70 <= region.phi_min < -69 and -11 < region.phi_max <= -10
    assert math.isclose(region.r_min, 4.0) and math.isclose(region.r_max, 4.0)
    # azimuths on an arc across +-180: 150..210 degrees
    arc = pose_spherical(np.linspace(150, 210, 31), -30.0, 4.0)
    region = spherical_range(arc)
    assert math.isclose(region.theta_start, 150.0) and math.isclose(region.theta_span, 60.0, abs_tol=1e-9)
    theta = region.sample(1000, rng)[:, 0]
    assert np.all(np.abs(wrap_degrees(theta - 180.0)) <= 30.0 + 1e-9)


def test_perturbation_sizes():
    poses = np.repeat(np.eye(4)[None], 2000, axis=0)
    moved = perturb_poses(poses, rotation_deg=2.0, translation=0.05, rng=np.random.default_rng(1))
    rotations = moved[:, :3, :3]
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, 1, 2), np.broadcast_to(np.eye(3), (2000, 3, 3)),
                               atol=1e-12)
    assert abs(moved[:, :3, 3].std() - 0.05) < 0.003
    angle = np.degrees(np.arccos(np.clip((np.trace(rotations, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    # the norm of a 3-d N(0, 2 deg) vector: mean 2 * sqrt(8 / pi) = 3.19 deg
    assert abs(angle.mean() - 2.0 * math.sqrt(8 / math.pi)) < 0.1
