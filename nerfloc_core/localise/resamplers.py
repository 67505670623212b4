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

Beyond the paper:

- :func:`mcl`: Monte Carlo localisation as Loc-NeRF (Maggio et al. 2023) runs it without
  odometry: systematic resampling in proportion to the weights (:func:`systematic_indices`), then
  motion noise on every particle, its scale annealed from iteration to iteration
  (:func:`annealed`). It always uses the weights' values.
- :func:`cem_smoothed`: CEM with de Boer et al.'s smoothed update: the new mean and variance are
  ``alpha`` times the elite's plus ``1 - alpha`` times the previous ones.

A trial names its resampler (``TrialConfig.resampler``) from the registry :data:`RESAMPLERS`, the
one list of names. Each is registered beside the function that makes its step from a trial's
config, with the settings it alone reads and their defaults, and the scene kinds it works on::

    @register("mcl", settings={"mcl_rotation_deg": 5.0, ...})
    def mcl_resampler(config, kind) -> Resample
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nerfloc_core.localise.metrics import top_indices
from nerfloc_core.localise.poses import perturb_poses, wrap_degrees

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


Gaussian = tuple[np.ndarray, np.ndarray]  # (mean (3,), std (3,)) of spherical particles (theta, phi, r)


def elite_gaussian(particles: np.ndarray, weights: np.ndarray, elite_fraction: float,
                   weighted: bool = False) -> Gaussian:
    """Mean and deviation per coordinate (theta's on the circle) of the elite (the
    ``elite_count`` highest weights) of spherical particles (n, 3), equally weighted or, with
    ``weighted``, by their weights (n,)."""
    best = top_indices(weights, elite_count(len(particles), elite_fraction))
    elite, share = particles[best], normalised(weights[best]) if weighted else None
    (theta_mean, theta_std), (phi_mean, phi_std), (r_mean, r_std) = (
        circular_mean_std(elite[:, 0], share), mean_std(elite[:, 1], share), mean_std(elite[:, 2], share))
    return np.array([theta_mean, phi_mean, r_mean]), np.array([theta_std, phi_std, r_std])


def spherical_particles(values: np.ndarray) -> np.ndarray:
    """Spherical particles (n, 3) made valid: theta wrapped to [-180, 180), phi clipped to
    [-90, 90], r kept positive."""
    values = values.copy()
    values[:, 0] = wrap_degrees(values[:, 0])
    values[:, 1] = np.clip(values[:, 1], -90.0, 90.0)
    values[:, 2] = np.maximum(values[:, 2], 1e-6)
    return values


def drawn(gaussian: Gaussian, n: int, rng: np.random.Generator) -> np.ndarray:
    """n spherical particles (n, 3) drawn from a diagonal Gaussian."""
    mean, std = gaussian
    return spherical_particles(mean + std * rng.standard_normal((n, 3)))


def cem(particles: np.ndarray, weights: np.ndarray, elite_fraction: float, rng: np.random.Generator,
        weighted: bool = False, min_std: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """One cross-entropy step on spherical particles (n, 3) = (theta, phi, r), degrees and units.

    The elite's Gaussian (:func:`elite_gaussian`), its deviations at least ``min_std`` (theta,
    phi, r), gives n new particles.
    """
    mean, std = elite_gaussian(particles, weights, elite_fraction, weighted)
    return drawn((mean, np.maximum(std, min_std)), len(particles), rng)


def population_gaussian(particles: np.ndarray) -> Gaussian:
    """Mean and deviation (theta's on the circle) of every particle (n, 3), equally weighted:
    the Gaussian that the first smoothed update starts from."""
    return elite_gaussian(particles, np.zeros(len(particles)), 1.0)


def cem_smoothed(particles: np.ndarray, weights: np.ndarray, previous: Gaussian, smoothing: float,
                 elite_fraction: float, rng: np.random.Generator, weighted: bool = False,
                 min_std: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, Gaussian]:
    """One smoothed cross-entropy step (de Boer et al. 2005, section 3.2) on spherical particles
    (n, 3): with the elite's Gaussian (mean m, variance v) and the previous one (m', v'),

        mean = m' + alpha * (m - m')  (theta's difference wrapped to +-180),
        variance = alpha * v + (1 - alpha) * v',   alpha = ``smoothing`` in (0, 1],

    deviations floored at ``min_std``. Returns the n new particles and the Gaussian they were
    drawn from (the next step's ``previous``). ``smoothing=1`` is :func:`cem`.
    """
    (mean, std), (previous_mean, previous_std) = elite_gaussian(particles, weights, elite_fraction, weighted), previous
    step = mean - previous_mean
    step[0] = wrap_degrees(step[0])
    blended_mean = previous_mean + smoothing * step
    blended_mean[0] = wrap_degrees(blended_mean[0])
    blended_std = np.sqrt(smoothing * std ** 2 + (1.0 - smoothing) * previous_std ** 2)
    gaussian = (blended_mean, np.maximum(blended_std, min_std))
    return drawn(gaussian, len(particles), rng), gaussian


def systematic_indices(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling (FilterPy's ``systematic_resample``; Kitagawa 1996): n indices (n,)
    into weights (n,) >= 0, particle i chosen about ``n * w_i / sum(w)`` times, from one uniform
    offset and n evenly spaced positions."""
    n = len(weights)
    positions = (rng.random() + np.arange(n)) / n
    cumulative = np.cumsum(normalised(weights))
    cumulative[-1] = 1.0  # against rounding: every position falls inside
    return np.searchsorted(cumulative, positions, side="right")


def annealed(start: float, anneal: float, iteration: int) -> float:
    """Motion noise at the resampling before ``iteration`` (2, 3, ...): ``start * anneal ** (iteration - 2)``."""
    return start * anneal ** (iteration - 2)


def mcl(particles: np.ndarray, weights: np.ndarray, perturb, rng: np.random.Generator) -> np.ndarray:
    """One Monte Carlo localisation step: particles (n, ...) resampled in proportion to their
    weights (n,) by :func:`systematic_indices`, then moved by ``perturb(particles, rng)``, the
    scene kind's motion noise (same shape out)."""
    return perturb(particles[systematic_indices(weights, rng)], rng)


def perturb_spherical(particles: np.ndarray, angle_deg: float, radius: float, rng: np.random.Generator) -> np.ndarray:
    """Spherical particles (n, 3) plus Gaussian noise: deviation ``angle_deg`` on theta and phi,
    ``radius`` on r."""
    noise = rng.standard_normal(particles.shape) * np.array([angle_deg, angle_deg, radius])
    return spherical_particles(particles + noise)


def pick_and_perturb(poses: np.ndarray, weights: np.ndarray, keep_fraction: float, rotation_deg: float,
                     translation: float, rng: np.random.Generator, weighted: bool = False) -> np.ndarray:
    """Keep the best ``ceil(keep_fraction * n)`` poses (n, 4, 4), best first; fill the rest with
    perturbations (:func:`~nerfloc_core.localise.poses.perturb_poses`) of kept poses taken in turn, or with
    ``weighted`` drawn in proportion to their weights (n,)."""
    n = len(poses)
    best = top_indices(weights, max(1, math.ceil(keep_fraction * n)))
    kept = poses[best]
    if weighted:
        parents = kept[rng.choice(len(kept), size=n - len(kept), p=normalised(weights[best]))]
    else:
        parents = kept[np.arange(n - len(kept)) % len(kept)]
    return np.concatenate([kept, perturb_poses(parents, rotation_deg, translation, rng)])


# ---- the registry ------------------------------------------------------------------------------

Resample = Callable[[np.ndarray, np.ndarray, int, np.random.Generator], np.ndarray]
# (particles, weights, iteration, rng) -> the particles of iteration (2, 3, ...)
KINDS = ("object", "forward")  # scene kinds: spherical particles (n, 3), poses (n, 4, 4)
PAPER_RESAMPLER = "paper"  # the default, and what rows written before trials named a resampler ran


@dataclass(frozen=True)
class Resampler:
    """A registered resampler: ``make(config, kind) -> Resample``, its step on a scene kind's
    particles from a trial's config (a TrialConfig); ``settings``, the TrialConfig settings it alone
    reads with their defaults (a grid states them for this resampler's trials only, so adding one
    renames no trial of another resampler); ``kinds``, the scene kinds it works on."""

    make: Callable[[Any, str], Resample]
    settings: dict[str, Any]
    kinds: tuple[str, ...]


RESAMPLERS: dict[str, Resampler] = {}


def register(name: str, settings: dict[str, Any] | None = None, kinds: tuple[str, ...] = KINDS):
    """Decorator adding a step maker to :data:`RESAMPLERS` under ``name``."""
    def add(make: Callable[[Any, str], Resample]) -> Callable[[Any, str], Resample]:
        RESAMPLERS[name] = Resampler(make, dict(settings or {}), kinds)
        return make
    return add


def make_resampler(config, kind: str) -> Resample:
    """The step of the resampler ``config`` names on a scene ``kind``'s particles."""
    return RESAMPLERS[config.resampler].make(config, kind)


def setting_default(setting: str) -> Any:
    """The default of a resampler's own setting (TrialConfig's default for it)."""
    return next(r.settings[setting] for r in RESAMPLERS.values() if setting in r.settings)


def resamplers_for(kind: str) -> list[str]:
    """The resamplers that work on scenes of ``kind``, in registry order."""
    return [name for name, r in RESAMPLERS.items() if kind in r.kinds]


def cem_min_std(config) -> tuple[float, float, float]:
    return config.cem_min_std_deg, config.cem_min_std_deg, config.cem_min_std_radius


@register(PAPER_RESAMPLER)
def paper_resampler(config, kind: str) -> Resample:
    """CEM on object scenes, pick-and-perturb on forward-facing ones."""
    weighted = config.resampling == "weighted"
    if kind == "object":
        return lambda p, w, iteration, rng: cem(p, w, config.cem_elite_fraction, rng, weighted, cem_min_std(config))
    return lambda p, w, iteration, rng: pick_and_perturb(p, w, config.keep_fraction, config.perturb_rotation_deg,
                                                         config.perturb_translation, rng, weighted)


@register("mcl", settings={"mcl_rotation_deg": 5.0, "mcl_translation": 0.1, "mcl_anneal": 0.85})
def mcl_resampler(config, kind: str) -> Resample:
    """Systematic resampling, then motion noise annealed by ``mcl_anneal`` per iteration:
    spherical on object scenes, about each camera's axes and in world translation on forward-facing ones."""
    move = perturb_spherical if kind == "object" else perturb_poses

    def step(particles, weights, iteration, rng):
        angle, shift = (annealed(start, config.mcl_anneal, iteration)
                        for start in (config.mcl_rotation_deg, config.mcl_translation))
        return mcl(particles, weights, lambda chosen, g: move(chosen, angle, shift, g), rng)

    return step


@register("cem_smoothed", settings={"cem_smoothing": 0.7}, kinds=("object",))  # a Gaussian over spherical particles
def smoothed_cem_resampler(config, kind: str) -> Resample:
    """CEM with the smoothed update, remembering the Gaussian of the last draw (the first update
    blends with the initial particles' own mean and deviation)."""
    weighted, last = config.resampling == "weighted", {}

    def step(particles, weights, iteration, rng):
        previous = last.get("gaussian") or population_gaussian(particles)
        new, last["gaussian"] = cem_smoothed(particles, weights, previous, config.cem_smoothing,
                                             config.cem_elite_fraction, rng, weighted, cem_min_std(config))
        return new

    return step
