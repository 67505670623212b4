"""Resampling: particles and weights in, the next iteration's particles out.

Both schemes use only the ranking of the weights (which particles are best), never their values.

- :func:`cem`: the cross-entropy method (de Boer et al. 2005) on spherical particles
  ``(theta, phi, r)``: fit a diagonal Gaussian to the elite and draw every particle anew.
- :func:`pick_and_perturb`: keep the best fraction of pose particles and fill the rest with
  small random perturbations of the kept ones.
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


def circular_mean_std(angles: np.ndarray) -> tuple[float, float]:
    """Mean direction and standard deviation (degrees) of azimuths that wrap at +-180.

    The mean is ``atan2(mean sin, mean cos)``; the deviation is the root mean square of each
    angle's wrapped difference from it, so elites on both sides of +-180 stay one cluster.
    """
    radians = np.radians(angles)
    mean = math.degrees(math.atan2(np.sin(radians).mean(), np.cos(radians).mean()))
    return mean, float(np.sqrt(np.mean(wrap_degrees(angles - mean) ** 2)))


def cem(particles: np.ndarray, weights: np.ndarray, elite_fraction: float, rng: np.random.Generator) -> np.ndarray:
    """One cross-entropy step on spherical particles (n, 3) = (theta, phi, r), degrees and units.

    The elite (the ``elite_count`` highest weights) gives a mean and a variance per coordinate
    (theta's on the circle); n new particles are drawn from that diagonal Gaussian. theta is
    wrapped to [-180, 180), phi clipped to [-90, 90], r kept positive.
    """
    elite = particles[top_indices(weights, elite_count(len(particles), elite_fraction))]
    theta_mean, theta_std = circular_mean_std(elite[:, 0])
    mean = np.array([theta_mean, elite[:, 1].mean(), elite[:, 2].mean()])
    std = np.array([theta_std, elite[:, 1].std(), elite[:, 2].std()])
    new = mean + std * rng.standard_normal((len(particles), 3))
    new[:, 0] = wrap_degrees(new[:, 0])
    new[:, 1] = np.clip(new[:, 1], -90.0, 90.0)
    new[:, 2] = np.maximum(new[:, 2], 1e-6)
    return new


def pick_and_perturb(poses: np.ndarray, weights: np.ndarray, keep_fraction: float, rotation_deg: float,
                     translation: float, rng: np.random.Generator) -> np.ndarray:
    """Keep the best ``ceil(keep_fraction * n)`` poses (n, 4, 4), best first; fill the rest with
    perturbations (:func:`~nerfloc_core.poses.perturb_poses`) of kept poses taken in turn."""
    n = len(poses)
    kept = poses[top_indices(weights, max(1, math.ceil(keep_fraction * n)))]
    parents = kept[np.arange(n - len(kept)) % len(kept)]
    return np.concatenate([kept, perturb_poses(parents, rotation_deg, translation, rng)])
