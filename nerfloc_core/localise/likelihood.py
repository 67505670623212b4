"""The paper's photometric error (Eq. 2), the SSIM patch error its Section 7 proposes, and the
particle weights (Eq. 3)."""

from __future__ import annotations

import torch


ERROR_METRICS = ("mae", "mse", "ssim")
PATCH_METRICS = ("ssim",)  # errors over whole 3x3 patches: patch mode only
PATCH_PIXELS = 9
SSIM_C1, SSIM_C2 = 0.01 ** 2, 0.03 ** 2  # Wang et al. (2004): (K L)^2 with K1 0.01, K2 0.03, colours in [0, 1]


def average_error(rendered: torch.Tensor, observed: torch.Tensor, colour_scale: float = 255.0,
                  metric: str = "mae") -> torch.Tensor:
    """Eq. 2: ``e_ave = 1/3 sum_c 1/N sum_ij |p_ij - p^_ij|`` per pose, on colours * colour_scale.

    rendered: (n_poses, n_pixels, 3); observed: (n_pixels, 3); both in [0, 1]. Returns (n_poses,).
    The square root of a squared scalar difference is its absolute value, so Eq. 2 as written
    (``metric="mae"``) is the mean absolute difference over pixels and channels. The text calls
    it a mean square error: ``metric="mse"`` is ``1/3 sum_c 1/N sum_ij (p_ij - p^_ij)^2``.
    Non-finite rendered colours raise ValueError: NaN weights would rank particles arbitrarily
    and still give plausible-looking pose errors.
    """
    if not torch.isfinite(rendered).all():
        raise ValueError("the field rendered non-finite colours (NaN or inf): check its weights and the scene")
    if metric == "ssim":
        return ssim_error(rendered, observed, colour_scale)
    difference = rendered - observed[None]
    if metric == "mse":
        return difference.square().mean(dim=(1, 2)) * colour_scale ** 2
    return difference.abs().mean(dim=(1, 2)) * colour_scale


def patch_ssim(rendered: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
    """SSIM of each rendered 3x3 patch against the observed one, per colour channel.

    rendered: (n_poses, 9 * n_patches, 3), observed: (9 * n_patches, 3), each patch's 9 pixels
    contiguous (``samplers.expand_patches``); colours in [0, 1]. Returns (n_poses, n_patches, 3).
    One window per patch with equal weights (the patch is the window): means, variances and the
    covariance over its 9 pixels, and Wang et al.'s constants C1 = (0.01)^2, C2 = (0.03)^2.
    """
    n_poses, n_pixels, channels = rendered.shape
    if n_pixels % PATCH_PIXELS:
        raise ValueError(f"SSIM compares 3x3 patches: {n_pixels} pixels are not whole patches of 9")
    x = rendered.reshape(n_poses, -1, PATCH_PIXELS, channels)
    y = observed.reshape(1, -1, PATCH_PIXELS, channels)
    mean_x, mean_y = x.mean(dim=2), y.mean(dim=2)
    dx, dy = x - mean_x[:, :, None], y - mean_y[:, :, None]
    var_x, var_y, cov = dx.square().mean(dim=2), dy.square().mean(dim=2), (dx * dy).mean(dim=2)
    return ((2 * mean_x * mean_y + SSIM_C1) * (2 * cov + SSIM_C2)
            / ((mean_x.square() + mean_y.square() + SSIM_C1) * (var_x + var_y + SSIM_C2)))


def ssim_error(rendered: torch.Tensor, observed: torch.Tensor, colour_scale: float = 255.0) -> torch.Tensor:
    """The SSIM patch error ``e = colour_scale * (1 - mean SSIM) / 2`` per pose, (n_poses,).

    The mean is over patches and channels (:func:`patch_ssim`). SSIM lies in [-1, 1], so e lies in
    [0, colour_scale], the range of Eq. 2's error on the same colours, and Eq. 3 turns it into
    weights with the same sigma_e.
    """
    return colour_scale * (1 - patch_ssim(rendered, observed).mean(dim=(1, 2))) / 2


def weights(errors: torch.Tensor, sigma_e: float = 2.0) -> torch.Tensor:
    """Eq. 3: ``w = exp(-e_ave / sigma_e)``, (n_poses,) -> (n_poses,), not normalised.

    The resamplers (CEM, pick-and-perturb) use only the ranking of the weights, so sigma_e and the
    colour scale change the reported weights but never which particles are kept.
    """
    return torch.exp(-errors / sigma_e)
