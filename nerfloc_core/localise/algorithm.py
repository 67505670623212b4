"""One localisation trial: the paper's Algorithm 1 (its configuration: :mod:`.config`; its
result: :mod:`.records`).

:func:`localisation_steps` is Algorithm 1 as a generator: every iteration it yields a
:class:`RenderRequest` (all particles x all selected pixels, one batch) and is sent back the
renderer's :class:`~nerfloc_core.render.renderer.Rendered` answer. :func:`run_trial` answers each request
with one ``render_pixels`` call; :func:`run_trials_batched` answers the requests of several trials
of the same dataset with one concatenated call, with identical results.

Likelihood: ``e_ave`` (Eq. 2) on colours scaled by ``colour_scale`` (default 255, 8-bit values)
and ``w = exp(-e_ave / sigma_e)``. In patch mode the error compares each rendered 3x3 patch with the
observed patch pixel by pixel, i.e. Eq. 2 over every pixel of every patch; ``error_metric="ssim"``
(patch mode only) instead scores each patch by its SSIM, the patch likelihood the paper's Section 7
proposes (:func:`nerfloc_core.localise.likelihood.ssim_error`). By default
(``resampling="elite"``) CEM and pick-and-perturb use only the ranking of the weights, so
``sigma_e`` and ``colour_scale`` change the reported ``best_weight`` but not the particles; with
``resampling="weighted"`` they use the values. ``error_metric`` and ``orb_detector`` select the
readings of the paper's other ambiguities (REPRODUCTION.md). ``resampler`` chooses the
resampling scheme: "paper" (CEM on object scenes, pick-and-perturb on forward-facing ones), or,
beyond the paper, "mcl" (Loc-NeRF's Monte Carlo localisation, both kinds) and "cem_smoothed"
(CEM with a smoothed update, object scenes).

Randomness: a trial's query view, pixels and particles come from three ``numpy`` generators
(see :func:`trial_generators`). With ``replicate`` unset (every grid written before replicates) they
are spawned from ``SeedSequence([seed, crc32(dataset)])`` and the seed also draws the query view,
so a seed is one start on one view. With ``replicate = r`` the query view is stated, test view
``r mod n_views`` (every view is used before any repeats), and the start (pixels and initial
particles) comes from its own stream, ``SeedSequence([seed, crc32(dataset), REPLICATE_STREAM, r])``:
replicates are independent starts by design. The same config gives identical results on CPU, batched or not;
trials that differ only in sampler or mode share the query view and the initial particles, so
comparisons between samplers are paired within a replicate.

Run one trial from the command line::

    python -m nerfloc_core.localise --dataset procedural --field procedural --sampler MSERrand \\
        --poses 45 --pixels 100 --pts 16 --seed 0 --json out.json --figure out.png

or localise a photo of the scene, whose pose is unknown (``--image``; :mod:`nerfloc_core.photo`)::

    python -m nerfloc_core.localise --checkpoint field.pt --dataset lego --image photo.png
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict, dataclass
from typing import Callable, Generator

import numpy as np
import torch

from nerfloc_core.fields.base import Field
from nerfloc_core.localise.config import QUERY_SPLIT, REPLICATE_STREAM, TEN_PERCENT, TrialConfig
from nerfloc_core.localise.likelihood import average_error, weights as likelihood_weights
from nerfloc_core.localise.metrics import pose_errors, top_indices
from nerfloc_core.localise.poses import perturb_poses, pose_spherical, spherical_range
from nerfloc_core.localise.records import IterationRecord, RenderRequest, Trace, TrialResult
from nerfloc_core.localise.resamplers import Resample, make_resampler
from nerfloc_core.localise.samplers import expand_patches, make_sampler, patch_centres, sampler_settings
from nerfloc_core.render.rays import pixel_rays
from nerfloc_core.render.renderer import Rendered, render_pixels, render_rays
from nerfloc_core.scene import SceneDataset

DEFAULT_MAX_POINTS_PER_CALL = 1 << 22  # points per batched render call in run_trials_batched


# ---- randomness -------------------------------------------------------------------------------

def trial_generators(config: TrialConfig) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """(query view, pixels, particles) generators: spawned from ``SeedSequence([seed, crc32(dataset)])``,
    or, for a replicate r, from ``SeedSequence([seed, crc32(dataset), REPLICATE_STREAM, r])`` (its own start)."""
    entropy = [config.seed, zlib.crc32(config.dataset.encode())]
    if config.replicate is not None:  # a tag first: SeedSequence ignores trailing zeros, so [s, c, 0] == [s, c]
        entropy += [REPLICATE_STREAM, config.replicate]
    query, pixels, particles = (np.random.default_rng(child) for child in np.random.SeedSequence(entropy).spawn(3))
    return query, pixels, particles


def resolve_query_view(config: TrialConfig, dataset: SceneDataset) -> int:
    """The configured test view; else replicate mod n_views; else one drawn uniformly from the seed."""
    n_views = dataset.split(QUERY_SPLIT)[0].shape[0]
    if config.query_view is not None:
        return config.query_view
    if config.replicate is not None:
        return config.replicate % n_views
    return int(trial_generators(config)[0].integers(n_views))


# ---- the pieces Algorithm 1 calls -------------------------------------------------------------

@dataclass(frozen=True)
class ParticleSearch:
    """How a scene kind's particles start, are resampled and become (P, 4, 4) poses.

    ``resample(particles, weights, iteration, rng)`` gives the particles of ``iteration`` (2, 3, ...).
    """

    initial: Callable[[np.random.Generator], np.ndarray]
    resample: Resample
    to_poses: Callable[[np.ndarray], np.ndarray]


def particle_search(config: TrialConfig, dataset: SceneDataset) -> ParticleSearch:
    """Object scenes: spherical particles in the training poses' range. Forward-facing scenes:
    perturbed training poses. Resampled by the configured resampler
    (:func:`~nerfloc_core.localise.resamplers.make_resampler`)."""
    train = dataset.poses["train"].double().numpy()
    if dataset.kind == "object":
        region = spherical_range(train)
        return ParticleSearch(initial=lambda rng: region.sample(config.n_poses, rng),
                              resample=make_resampler(config, "object"),
                              to_poses=lambda p: pose_spherical(p[:, 0], p[:, 1], p[:, 2]))

    def initial(rng):
        starts = train[rng.integers(len(train), size=config.n_poses)]
        return perturb_poses(starts, config.init_rotation_deg, config.init_translation, rng)

    return ParticleSearch(initial=initial, resample=make_resampler(config, "forward"), to_poses=lambda p: p)


def pixel_plan(config: TrialConfig, image: torch.Tensor, rng: np.random.Generator) -> Callable[[], np.ndarray]:
    """The draw function of the configured sampler on the observed image (H, W, 3) in [0, 1].

    Pixel mode: ``n_pixels`` pixels. Patch mode: ``round(n_pixels / 9)`` centres at least one
    pixel from the border, each expanded to its 3x3 patch. Returns () -> (k, 2) int64.
    """
    image_u8 = (image.clamp(0, 1) * 255.0).round().to(torch.uint8).numpy()
    settings = {name: getattr(config, name) for name in sampler_settings(config.sampler)}
    if config.mode == "pixel":
        return make_sampler(config.sampler, image_u8, config.n_pixels, rng, **settings)
    draw_centres = make_sampler(config.sampler, image_u8, patch_centres(config.n_pixels), rng, margin=1, **settings)
    return lambda: expand_patches(draw_centres())


def iteration_record(iteration: int, poses: np.ndarray, weights: np.ndarray, top: np.ndarray, truth: np.ndarray,
                     max_distance: float, forward_passes: int, points_evaluated: int) -> IterationRecord:
    errors = pose_errors(truth, poses[top], max_distance)
    return IterationRecord(iteration=iteration, best_weight=float(weights[top[0]]),
                           cumulative_forward_passes=forward_passes,
                           cumulative_points_evaluated=points_evaluated, **asdict(errors))


# ---- Algorithm 1 ------------------------------------------------------------------------------

def localisation_steps(config: TrialConfig, dataset: SceneDataset, query_image: torch.Tensor,
                       query_pose: torch.Tensor, start: np.ndarray | None = None
                       ) -> Generator[RenderRequest, Rendered, Trace]:
    """Algorithm 1. query_image: (H, W, 3) in [0, 1]; query_pose: (4, 4), used only for the metrics.

    Iteration 1's particles are drawn from the pose range with equal weights, or are ``start``
    (n_poses particles of the scene kind: spherical (n, 3) or poses (n, 4, 4); a tracked frame's
    motion prediction, :mod:`nerfloc_core.track`); every later
    iteration resamples from the previous weights ``w = exp(-e_ave / sigma_e)`` (divided by the
    largest, so that none underflows: the resamplers use ranks and proportions only).
    """
    _, pixel_rng, particle_rng = trial_generators(config)
    search = particle_search(config, dataset)
    draw_pixels = pixel_plan(config, query_image, pixel_rng)
    truth = query_pose.double().numpy()
    trace, forward_passes, points_evaluated = Trace(), 0, 0
    particles = search.initial(particle_rng) if start is None else np.array(start, dtype=np.float64)
    for iteration in range(1, config.iterations + 1):
        if iteration > 1:
            particles = search.resample(particles, relative, iteration, particle_rng)
        poses, pixels = search.to_poses(particles), draw_pixels()
        rendered = yield RenderRequest(torch.as_tensor(poses, dtype=torch.float32), torch.as_tensor(pixels),
                                       config.n_pts)
        observed = query_image[pixels[:, 0], pixels[:, 1]]
        errors = average_error(rendered.rgb, observed, config.colour_scale, config.error_metric)
        errors = errors.double()
        weights = likelihood_weights(errors, config.sigma_e).numpy()  # Eq. 3, as reported
        # Eq. 3 over its largest value: the same ranking and proportions, but the best particles'
        # weights cannot underflow to ties (squared errors on 8-bit colours reach exp(-1e4))
        relative = likelihood_weights(errors - errors.min(), config.sigma_e).numpy()
        forward_passes += rendered.points_queried
        points_evaluated += rendered.points_evaluated
        top = top_indices(relative, config.n_top)
        trace.iterations.append(iteration_record(iteration, poses, weights, top, truth, dataset.max_distance,
                                                 forward_passes, points_evaluated))
    trace.top_poses, trace.top_weights, trace.pixels, trace.final_poses = poses[top], weights[top], pixels, poses
    return trace


# ---- drivers ----------------------------------------------------------------------------------

def field_device(field: Field) -> torch.device:
    parameter = next(iter(field.parameters()), None)
    return parameter.device if parameter is not None else torch.device("cpu")


def trial_result(config: TrialConfig, query_view: int, trace: Trace, wall_seconds: float) -> TrialResult:
    last = trace.iterations[-1]
    to_10pct = next((r.cumulative_forward_passes for r in trace.iterations if r.error_pct <= TEN_PERCENT), None)
    return TrialResult(config=config, query_view=query_view, error_pct=last.error_pct,
                       translation_error_pct=last.translation_error_pct, rotation_error_pct=last.rotation_error_pct,
                       rotation_error_deg=last.rotation_error_deg, forward_passes=last.cumulative_forward_passes,
                       points_evaluated=last.cumulative_points_evaluated,
                       forward_passes_to_10pct=to_10pct, n_pixels_rendered=len(trace.pixels),
                       iterations=trace.iterations, top_poses=trace.top_poses.tolist(),
                       top_weights=trace.top_weights.tolist(), pixels=trace.pixels.tolist(),
                       wall_seconds=wall_seconds, final_poses=trace.final_poses.tolist())


def start_trial(config: TrialConfig, dataset: SceneDataset, start: np.ndarray | None = None):
    """(query view, Algorithm 1's generator) of a config checked against ``dataset``; ``start``:
    the initial particles, else drawn (:func:`localisation_steps`)."""
    query_view = resolve_query_view(config, dataset)
    images, poses = dataset.split(QUERY_SPLIT)
    return query_view, localisation_steps(config, dataset, images[query_view], poses[query_view], start)


@torch.no_grad()
def run_trial(config: TrialConfig, field: Field, dataset: SceneDataset, device=None,
              start: np.ndarray | None = None) -> TrialResult:
    """One trial, every render request answered by one ``render_pixels`` call on ``device``
    (default: the field's); ``start``: its initial particles, else drawn from the pose range."""
    config.check_dataset(dataset)
    if start is not None and len(start) != config.n_poses:
        raise ValueError(f"the start has {len(start)} particles, but n_poses is {config.n_poses}")
    device = torch.device(device) if device is not None else field_device(field)
    began = time.perf_counter()
    query_view, steps = start_trial(config, dataset, start)
    request = next(steps)
    while True:
        out = render_pixels(field, dataset.camera, request.poses.to(device), request.pixels.to(device), request.n_pts)
        try:
            request = steps.send(Rendered(rgb=out.rgb.cpu(), points_queried=out.points_queried,
                                          points_evaluated=out.points_evaluated))
        except StopIteration as stop:
            return trial_result(config, query_view, stop.value, time.perf_counter() - began)


def render_requests(field: Field, dataset: SceneDataset, requests: list[RenderRequest], device,
                    chunk_points: int | None = None) -> list[Rendered]:
    """Answer several requests with the same n_pts by one concatenated ``render_rays`` call."""
    rays = [pixel_rays(dataset.camera, r.poses.to(device), r.pixels.to(device)) for r in requests]
    origins = torch.cat([o.reshape(-1, 3) for o, _ in rays])
    directions = torch.cat([d.reshape(-1, 3) for _, d in rays])
    out = render_rays(field, dataset.camera, origins, directions, requests[0].n_pts, chunk_points)
    sizes = [r.poses.shape[0] * r.pixels.shape[0] for r in requests]
    return [Rendered(rgb=part.reshape(r.poses.shape[0], r.pixels.shape[0], 3), points_queried=size * r.n_pts,
                     points_evaluated=int(evaluated.sum()))
            for r, part, evaluated, size in zip(requests, out.rgb.cpu().split(sizes), out.evaluated_per_ray.split(sizes),
                                                 sizes)]


def batches(requests: dict[int, RenderRequest], max_points: int) -> list[list[int]]:
    """Group request keys with equal n_pts, in order, at most ``max_points`` points a group
    (a request larger than that is a group of its own)."""
    groups, points = [], []
    for key, request in requests.items():
        size = request.poses.shape[0] * request.pixels.shape[0] * request.n_pts
        for group, total in zip(groups, points):
            if requests[group[0]].n_pts == request.n_pts and total[0] + size <= max_points:
                group.append(key)
                total[0] += size
                break
        else:
            groups.append([key])
            points.append([size])
    return groups


@torch.no_grad()
def run_trials_batched(configs: list[TrialConfig], field: Field, dataset: SceneDataset, device=None,
                       max_points_per_call: int = DEFAULT_MAX_POINTS_PER_CALL,
                       chunk_points: int | None = None) -> list[TrialResult]:
    """Run several trials of one dataset in lock-step, their render requests concatenated into
    calls of at most ``max_points_per_call`` points. Results equal ``run_trial``'s one by one;
    each trial's ``wall_seconds`` is the batch's wall time divided by the number of trials."""
    for config in configs:
        config.check_dataset(dataset)
    device = torch.device(device) if device is not None else field_device(field)
    start = time.perf_counter()
    started = [start_trial(config, dataset) for config in configs]
    pending = {i: steps.send(None) for i, (_, steps) in enumerate(started)}
    traces: dict[int, Trace] = {}
    while pending:
        for group in batches(pending, max_points_per_call):
            answers = render_requests(field, dataset, [pending[i] for i in group], device, chunk_points)
            for i, answer in zip(group, answers):
                try:
                    pending[i] = started[i][1].send(answer)
                except StopIteration as stop:
                    traces[i] = stop.value
                    del pending[i]
    wall = (time.perf_counter() - start) / max(1, len(configs))
    return [trial_result(config, started[i][0], traces[i], wall) for i, config in enumerate(configs)]


# ---- loading --------------------------------------------------------------------------------

def load_trial_dataset(name: str, format: str | None = None, data_root=None, query_images: bool = True,
                       cache=None, **options) -> SceneDataset:
    """A dataset as a trial needs it: for the procedural scenes, only the test views are rendered
    (a trial reads the train split's poses, never its images), and none without ``query_images``
    (a photo is the query); with ``cache`` (a folder: a launch's models location) the rendering is
    read from there, or rendered once and kept there (test views one at a time, when first used),
    the same files a launch renders."""
    from nerfloc_core.datasets import dataset_format, load_dataset

    if dataset_format(name, format) == "procedural":
        options = {"splits": (QUERY_SPLIT,) if query_images else (), **options}
        if cache is not None and options["splits"]:
            from nerfloc_core.datasets.procedural import cached_rendering

            return cached_rendering(cache, name.endswith("_forward"), **options)
    return load_dataset(name, format, data_root, **options)
