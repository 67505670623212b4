import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from nerfloc_core.localise.likelihood import average_error, weights
from nerfloc_core.localise.metrics import pose_errors, psnr, top_indices


def test_pure_translation_and_rotation_errors():
    truth = np.eye(4)
    shifted = np.eye(4)
    shifted[:3, 3] = [0.0, 1.2, 0.0]
    errors = pose_errors(truth, shifted[None], max_distance=12.0)
    assert math.isclose(errors.error_pct, 10.0) and math.isclose(errors.translation_error_pct, 10.0)
    assert errors.rotation_error_pct == 0.0 and errors.rotation_error_deg == 0.0

    turned = np.eye(4)
    turned[:3, :3] = Rotation.from_rotvec([0.0, 9.0, 0.0], degrees=True).as_matrix()  # yaw: view direction turns 9 deg
    errors = pose_errors(truth, turned[None], max_distance=2.0)
    assert math.isclose(errors.rotation_error_pct, 5.0) and math.isclose(errors.rotation_error_deg, 9.0)
    assert errors.translation_error_pct == 0.0
    # the test point [1, 1, 1] moves by |R p - p|
    moved = np.linalg.norm(turned[:3, :3] @ np.ones(3) - np.ones(3))
    assert math.isclose(errors.error_pct, moved / 2.0 * 100.0)

    rolled = np.eye(4)
    rolled[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 30.0], degrees=True).as_matrix()  # roll: view direction unchanged
    errors = pose_errors(truth, rolled[None], 12.0)
    assert errors.rotation_error_pct < 1e-6 and math.isclose(errors.rotation_error_deg, 30.0)


def test_errors_average_over_estimates():
    estimates = np.repeat(np.eye(4)[None], 4, axis=0)
    estimates[:, 2, 3] = [0.0, 0.0, 2.4, 2.4]
    assert math.isclose(pose_errors(np.eye(4), estimates, 12.0).translation_error_pct, 10.0)


def test_eq2_error_and_eq3_weights():
    observed = torch.tensor([[0.0, 0.5, 1.0], [1.0, 1.0, 1.0]])
    rendered = torch.stack([observed, observed + torch.tensor([[0.1, -0.1, 0.0], [0.0, 0.0, -0.3]])])
    errors = average_error(rendered, observed, colour_scale=255.0)
    torch.testing.assert_close(errors, torch.tensor([0.0, 255.0 * 0.5 / 6.0]))
    torch.testing.assert_close(weights(errors, sigma_e=2.0), torch.exp(-errors / 2.0))
    assert top_indices(np.array([0.2, 0.9, 0.9, 0.1]), 3).tolist() == [1, 2, 0]


def test_eq2_as_written_is_the_mean_absolute_difference_and_mse_the_texts_reading():
    rendered = torch.tensor([[[0.5, 0.5, 0.5], [1.0, 1.0, 1.0]]])
    observed = torch.tensor([[0.4, 0.5, 0.6], [1.0, 0.8, 1.0]])
    assert torch.allclose(average_error(rendered, observed), torch.tensor([255.0 * 0.4 / 6]))
    assert torch.allclose(average_error(rendered, observed, metric="mse"),
                          torch.tensor([255.0 ** 2 * (0.01 + 0.01 + 0.04) / 6]))


def test_psnr_of_a_uniform_error_and_of_clamped_colours():
    target = torch.full((4, 4, 3), 0.5)
    assert math.isclose(psnr(target + 0.1, target), 20.0, rel_tol=1e-6)  # mse 0.01
    assert math.isclose(psnr(torch.full((4, 4, 3), 3.0), torch.full((4, 4, 3), 0.9)), 20.0, rel_tol=1e-5)  # clamped to 1


def test_an_unknown_true_pose_gives_nan_errors_not_an_exception():
    errors = pose_errors(np.full((4, 4), np.nan), np.eye(4)[None], 12.0)
    assert all(np.isnan(value) for value in vars(errors).values())


def test_patch_ssim_is_scikit_images_on_each_3x3_patch():
    """One window per patch, equal weights, population statistics, Wang et al.'s constants: the
    centre value of scikit-image's SSIM map with a 3x3 uniform window, per patch and channel."""
    from skimage.metrics import structural_similarity

    from nerfloc_core.localise.likelihood import patch_ssim

    rng = np.random.default_rng(4)
    observed = rng.random((5 * 9, 3))
    rendered = np.stack([observed + rng.normal(0, scale, observed.shape) for scale in (0.0, 0.05, 0.3)]).clip(0, 1)
    ours = patch_ssim(torch.as_tensor(rendered), torch.as_tensor(observed)).numpy()  # (3 poses, 5 patches, 3)
    for pose in range(3):
        for patch in range(5):
            for channel in range(3):
                x = rendered[pose, patch * 9:(patch + 1) * 9, channel].reshape(3, 3)
                y = observed[patch * 9:(patch + 1) * 9, channel].reshape(3, 3)
                _, full = structural_similarity(x, y, win_size=3, data_range=1.0, use_sample_covariance=False,
                                                gaussian_weights=False, full=True)
                assert math.isclose(ours[pose, patch, channel], full[1, 1], rel_tol=1e-9, abs_tol=1e-12)
    assert np.allclose(ours[0], 1.0)


def test_the_ssim_error_is_zero_for_identical_patches_grows_with_noise_and_needs_whole_patches():
    rng = np.random.default_rng(5)
    observed = torch.as_tensor(rng.random((4 * 9, 3)))
    rendered = torch.stack([observed + torch.as_tensor(rng.normal(0, s, observed.shape)) for s in (0.0, 0.02, 0.2)])
    errors = average_error(rendered.clamp(0, 1), observed, metric="ssim")
    assert errors[0] == 0.0 and 0 < errors[1] < errors[2] <= 255.0
    with pytest.raises(ValueError, match="whole patches of 9"):
        average_error(rendered[:, :10], observed[:10], metric="ssim")
