"""Resampling: particles and weights in, the next iteration's particles out.

By default both schemes use only the ranking of the weights (which particles are best), never
their values; with ``weighted=True`` they use the values too (the paper's "sample poses based on
weights", Algorithm 1, where ``sigma_e`` "controls the weighting"):

- :func:`cem`: the cross-entropy method (de Boer et al. 2005) on spherical particles
  ``(theta, phi, r)``: fit a diagonal Gaussian to the elite (weighted: its weight-averaged mean and
  variance) and draw every particle anew; ``min_std`` is an optional floor on its deviations.
- :func:`pick_and_perturb`: keep the best fraction of pose particles and fill the rest with
  small random perturbations of the kept ones (taken in turn; weighted: drawn in proportion to
  their weights).
"""

from __future__ import annotations

import math

import numpy as np

from nerfloc_core.metrics import top_indices
from nerfloc_core.poses import perturb_poses, wrap_degrees

MIN_ELITE = 2  # a variance needs at least two particles


def elite_count(n_particles: int, fraction: float) -> int:
    """``ceil(fraction * n_particles)``, at least MIN_ELITE and at most n_particles."""
    return min(n_particles, max(MIN_ELITE, math.ceil(fraction * n_particles)))


def circular_mean_std(angles: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, float]:
    """Mean direction and standard deviation (degrees) of azimuths that wrap at +-180.

    The mean is ``atan2(mean sin, mean cos)``; the deviation is the root mean square of each
    angle's wrapped difference from it, so elites on both sides of +-180 stay one cluster.
    ``weights`` (n,) make both weighted averages (default: equal).
    """
    radians = np.radians(angles)
    mean = math.degrees(math.atan2(np.average(np.sin(radians), weights=weights),
                                   np.average(np.cos(radians), weights=weights)))
    return mean, float(np.sqrt(np.average(wrap_degrees(angles - mean) ** 2, weights=weights)))


def mean_std(values: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, float]:
    """Mean and standard deviation of values (n,), weighted by ``weights`` (n,) (default: equal)."""
    if weights is None:
        return float(values.mean()), float(values.std())
    mean = float(np.average(values, weights=weights))
    return mean, float(np.sqrt(np.average((values - mean) ** 2, weights=weights)))


def normalised(weights: np.ndarray) -> np.ndarray:
    """weights (n,) >= 0 scaled to sum to 1 (equal when they all underflow to 0)."""
    total = weights.sum()
    return weights / total if total > 0 else np.full(len(weights), 1.0 / len(weights))


def cem(particles: np.ndarray, weights: np.ndarray, elite_fraction: float, rng: np.random.Generator,
        weighted: bool = False, min_std: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """One cross-entropy step on spherical particles (n, 3) = (theta, phi, r), degrees and units.

    The elite (the ``elite_count`` highest weights) gives a mean and a variance per coordinate
    (theta's on the circle), equally weighted or, with ``weighted``, weighted by their weights
    (n,); the deviations are at least ``min_std`` (theta, phi, r). n new particles are drawn
    from that diagonal Gaussian. theta is wrapped to [-180, 180), phi clipped to [-90, 90], r
    kept positive.
    """
    best = top_indices(weights, elite_count(len(particles), elite_fraction))
    elite, share = particles[best], normalised(weights[best]) if weighted else None
    theta_mean, theta_std = circular_mean_std(elite[:, 0], share)
    phi_mean, phi_std = mean_std(elite[:, 1], share)
    r_mean, r_std = mean_std(elite[:, 2], share)
    mean = np.array([theta_mean, phi_mean, r_mean])
    std = np.maximum(np.array([theta_std, phi_std, r_std]), min_std)
    new = mean + std * rng.standard_normal((len(particles), 3))
    new[:, 0] = wrap_degrees(new[:, 0])
    new[:, 1] = np.clip(new[:, 1], -90.0, 90.0)
    new[:, 2] = np.maximum(new[:, 2], 1e-6)
    return new


def pick_and_perturb(poses: np.ndarray, weights: np.ndarray, keep_fraction: float, rotation_deg: float,
                     translation: float, rng: np.random.Generator, weighted: bool = False) -> np.ndarray:
    """Keep the best ``ceil(keep_fraction * n)`` poses (n, 4, 4), best first; fill the rest with
    perturbations (:func:`~nerfloc_core.poses.perturb_poses`) of kept poses taken in turn, or with
    ``weighted`` drawn in proportion to their weights (n,)."""
    n = len(poses)
    best = top_indices(weights, max(1, math.ceil(keep_fraction * n)))
    kept = poses[best]
    if weighted:
        parents = kept[rng.choice(len(kept), size=n - len(kept), p=normalised(weights[best]))]
    else:
        parents = kept[np.arange(n - len(kept)) % len(kept)]
    return np.concatenate([kept, perturb_poses(parents, rotation_deg, translation, rng)])
