"""The paper's photometric error (Eq. 2) and particle weights (Eq. 3)."""

from __future__ import annotations

import torch


ERROR_METRICS = ("mae", "mse")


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
    difference = rendered - observed[None]
    if metric == "mse":
        return difference.square().mean(dim=(1, 2)) * colour_scale ** 2
    return difference.abs().mean(dim=(1, 2)) * colour_scale


def weights(errors: torch.Tensor, sigma_e: float = 2.0) -> torch.Tensor:
    """Eq. 3: ``w = exp(-e_ave / sigma_e)``, (n_poses,) -> (n_poses,), not normalised.

    The resamplers (CEM, pick-and-perturb) use only the ranking of the weights, so sigma_e and the
    colour scale change the reported weights but never which particles are kept.
    """
    return torch.exp(-errors / sigma_e)
