"""Pixel samplers: which pixels of the observed image are rendered, each iteration.

A sampler is one small function registered by name::

    @register("rand")
    def rand(image, n, rng, margin) -> Callable[[], np.ndarray]

It sees the observed image ``(H, W, 3)`` uint8, the number of pixels (or patch centres) ``n``, a
``numpy.random.Generator``, and a ``margin``: candidates closer than ``margin`` to the border are
not allowed (1 in patch mode, so every 3x3 patch fits). It returns a draw function called once per
iteration, giving ``(k, 2)`` int64 ``(row, col)`` pixels, all distinct. Fixed samplers return the
same array every time; ``...rand`` samplers draw anew from their pool.

Samplers that differ only in their pool come in pairs from one factory: a keypoint detector's
(``register_keypoint_samplers``: SIFT, GFTT, FAST, AKAZE) or a region of pixels'
(``register_region_samplers``: MSER, Canny edges) gives ``<name>`` and ``<name>rand``.

Fewer candidates than asked: a sampler never repeats a pixel and never invents one. When its
pool holds fewer than ``n`` distinct pixels it uses the whole pool (``k < n``), every iteration;
the caller records ``k``. An empty pool raises ``ValueError`` before any rendering.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
from collections import OrderedDict
from typing import Callable

import cv2
import numpy as np

Draw = Callable[[], np.ndarray]
Sampler = Callable[[np.ndarray, int, np.random.Generator, int], Draw]

SAMPLERS: dict[str, Sampler] = {}
ORB_POOL_SIZE = 5000  # keypoints asked of ORB by ORBrand ("a large number of initial features")
# ORB detectors (a trial's ``orb_detector``): "strongest" (the default) asks for ORB_POOL_SIZE
# keypoints with lower thresholds than OpenCV's (keypoints near the border and on weak corners, so
# small images have a pool too) and ORB keeps the strongest N; "opencv" is
# ``cv2.ORB_create(nfeatures=...)`` with OpenCV's own defaults (no keypoint within 31 pixels of the
# border), N keypoints for ORB. The reproduction grids choose "opencv": REPRODUCTION.md measures both.
DEFAULT_ORB_DETECTOR = "strongest"
ORB_SETTINGS = {"strongest": dict(scaleFactor=1.2, nlevels=8, edgeThreshold=8, patchSize=15, fastThreshold=10),
                "opencv": {}}
# OpenCV's MSER region-area limits in pixels, meant for images of at least 200x200 (the staged
# nerf_synthetic size). On smaller images they are scaled down with the image area: left as they
# are, a 100x100 view's whole frame (background included) is one "stable" region, and MSER
# degenerates into uniform random sampling.
MSER_MIN_AREA, MSER_MAX_AREA, MSER_REFERENCE_AREA = 60, 14400, 200 * 200


def register(name: str):
    """Decorator adding a sampler to :data:`SAMPLERS` under ``name``."""
    def add(sampler: Sampler) -> Sampler:
        SAMPLERS[name] = sampler
        return sampler
    return add


def sampler_settings(name: str) -> dict[str, object]:
    """The trial settings sampler ``name`` takes (its keyword arguments after image, n, rng and
    margin) with their defaults, e.g. ``{"orb_detector": "opencv"}`` for ORB."""
    parameters = list(inspect.signature(SAMPLERS[name]).parameters.values())[4:]
    return {p.name: p.default for p in parameters}


def make_sampler(name: str, image: np.ndarray, n: int, rng: np.random.Generator, margin: int = 0,
                 **settings) -> Draw:
    """The draw function of sampler ``name`` on ``image`` (H, W, 3) uint8; raises if its pool is empty.

    ``settings`` are the trial's sampler settings (e.g. ``orb_detector``); each sampler receives
    those its function names as keyword arguments.
    """
    sampler = SAMPLERS[name]
    accepted = inspect.signature(sampler).parameters
    return sampler(image, n, rng, margin, **{k: v for k, v in settings.items() if k in accepted})


# ---- candidate pools --------------------------------------------------------------------------

POOL_CACHE_SIZE = 64  # detections kept per process: trials of one scene share their query views


def cached_pool(detect):
    """Memoise a pool detector ``detect(image, *args)`` on the image's content and the arguments.

    Detection is deterministic, and a worker runs many trials on the same few query views (a
    view is drawn from the seed), so each view is detected once per process. Callers get a
    read-only array.
    """
    cache: OrderedDict = OrderedDict()

    @functools.wraps(detect)
    def pool(image: np.ndarray, *args):
        key = (hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest(), image.shape, args)
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        found = detect(image, *args)
        found.setflags(write=False)
        cache[key] = found
        if len(cache) > POOL_CACHE_SIZE:
            cache.popitem(last=False)
        return found

    return pool

def inside(pixels: np.ndarray, shape: tuple[int, ...], margin: int) -> np.ndarray:
    """The rows of ``pixels`` (m, 2) at least ``margin`` away from the border of an image of ``shape``."""
    rows, cols = pixels[:, 0], pixels[:, 1]
    keep = (rows >= margin) & (rows < shape[0] - margin) & (cols >= margin) & (cols < shape[1] - margin)
    return pixels[keep]


def unique_in_order(pixels: np.ndarray) -> np.ndarray:
    """Distinct rows of ``pixels`` (m, 2), keeping the first occurrence's order."""
    _, first = np.unique(pixels, axis=0, return_index=True)
    return pixels[np.sort(first)]


def all_pixels(image: np.ndarray, margin: int) -> np.ndarray:
    """Every allowed pixel, row-major: (m, 2)."""
    rows, cols = np.mgrid[margin:image.shape[0] - margin, margin:image.shape[1] - margin]
    return np.stack([rows.ravel(), cols.ravel()], -1).astype(np.int64)


def grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)


def keypoint_pixels(keypoints, shape: tuple[int, ...], margin: int) -> np.ndarray:
    """Distinct pixels (m, 2) of OpenCV keypoints at least ``margin`` from the border, strongest
    response first (a stable sort: detectors that report no response keep their own order;
    keypoints of several pyramid levels can round to one pixel)."""
    keypoints = sorted(keypoints, key=lambda kp: -kp.response)
    if not keypoints:
        return np.zeros((0, 2), np.int64)
    pixels = np.array([[round(kp.pt[1]), round(kp.pt[0])] for kp in keypoints], np.int64)
    return unique_in_order(inside(pixels, shape, margin))


@cached_pool
def orb_keypoints(image: np.ndarray, max_count: int, margin: int, detector: str = DEFAULT_ORB_DETECTOR) -> np.ndarray:
    """Distinct pixels (m, 2) of up to ``max_count`` ORB keypoints, strongest response first,
    found with the settings of ``detector`` (a key of ORB_SETTINGS)."""
    keypoints = cv2.ORB_create(nfeatures=max_count, **ORB_SETTINGS[detector]).detect(grey(image), None)
    return keypoint_pixels(keypoints, image.shape, margin)


# Keypoint detectors beyond ORB, OpenCV's defaults, each made for a largest keypoint count:
# SIFT, GFTT (Shi-Tomasi corners, cv2.goodFeaturesToTrack's strongest corners with quality at
# least 1% of the best), FAST (FAST-9 corners with non-maximum suppression) and AKAZE (nonlinear
# scale-space blobs; detector threshold 0.001). AKAZE is in OpenCV 4's main modules and in OpenCV
# 5's contrib ones (cv2.xfeatures2d), hence the opencv-contrib-python-headless build.
def akaze_create():
    """OpenCV's AKAZE detector with its default settings, wherever this OpenCV build keeps it."""
    return cv2.AKAZE_create() if hasattr(cv2, "AKAZE_create") else cv2.xfeatures2d.AKAZE_create()


DETECTORS = {
    "SIFT": lambda count: cv2.SIFT_create(nfeatures=count),
    "GFTT": lambda count: cv2.GFTTDetector_create(maxCorners=count),
    "FAST": lambda count: cv2.FastFeatureDetector_create(),
    "AKAZE": lambda count: akaze_create(),
}


@cached_pool
def detector_keypoints(image: np.ndarray, detector: str, max_count: int, margin: int) -> np.ndarray:
    """Distinct pixels (m, 2) of up to ``max_count`` keypoints of ``detector`` (a key of
    DETECTORS), strongest response first."""
    keypoints = DETECTORS[detector](max_count).detect(grey(image), None)
    return keypoint_pixels(keypoints, image.shape, margin)[:max_count]


# Canny's hysteresis thresholds on 8-bit grey levels (the values of OpenCV's tutorial).
CANNY_LOW, CANNY_HIGH = 50, 150


@cached_pool
def edge_pixels(image: np.ndarray, margin: int) -> np.ndarray:
    """Every pixel on a Canny edge, row-major: (m, 2)."""
    edges = cv2.Canny(grey(image), CANNY_LOW, CANNY_HIGH)
    return inside(np.argwhere(edges > 0).astype(np.int64), image.shape, margin)


@cached_pool
def mser_pixels(image: np.ndarray, margin: int) -> np.ndarray:
    """Every distinct pixel inside any MSER region, row-major: (m, 2).

    OpenCV's default settings, with the area limits scaled down on images under 200x200.
    """
    scale = min(1.0, image.shape[0] * image.shape[1] / MSER_REFERENCE_AREA)
    mser = cv2.MSER_create(min_area=max(1, round(MSER_MIN_AREA * scale)), max_area=round(MSER_MAX_AREA * scale))
    regions, _ = mser.detectRegions(grey(image))
    if not regions:
        return np.zeros((0, 2), np.int64)
    covered = np.zeros(image.shape[:2], bool)  # the regions overlap: a mask keeps each pixel once
    points = np.concatenate(regions)  # (x, y)
    covered[points[:, 1], points[:, 0]] = True
    return inside(np.argwhere(covered).astype(np.int64), image.shape, margin)


def choose(pool: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``min(n, len(pool))`` distinct rows of ``pool``, uniformly without replacement."""
    return pool[rng.choice(len(pool), size=min(n, len(pool)), replace=False)]


def checked(pool: np.ndarray, name: str) -> np.ndarray:
    if len(pool) == 0:
        raise ValueError(f"sampler {name!r} found no candidate pixels in the observed image")
    return pool


def fixed(pixels: np.ndarray) -> Draw:
    return lambda: pixels


def redrawn(pool: np.ndarray, n: int, rng: np.random.Generator) -> Draw:
    return lambda: choose(pool, n, rng)


# ---- the samplers -----------------------------------------------------------------------------

@register("rand")
def rand(image, n, rng, margin):
    """N uniform random pixels, new each iteration."""
    return redrawn(all_pixels(image, margin), n, rng)


@register("randfix")
def randfix(image, n, rng, margin):
    """N uniform random pixels drawn once."""
    return fixed(choose(all_pixels(image, margin), n, rng))


@register("ORB")
def orb(image, n, rng, margin, orb_detector=DEFAULT_ORB_DETECTOR):
    """The N strongest distinct ORB keypoint pixels, fixed: of one detection of up to ORB_POOL_SIZE
    ("strongest"), or of OpenCV's ``ORB_create(nfeatures=N)`` ("opencv")."""
    count = max(ORB_POOL_SIZE, n) if orb_detector == "strongest" else n
    return fixed(checked(orb_keypoints(image, count, margin, orb_detector), "ORB")[:n].copy())


@register("ORBrand")
def orb_rand(image, n, rng, margin, orb_detector=DEFAULT_ORB_DETECTOR):
    """N drawn each iteration from a pool of up to ORB_POOL_SIZE ORB keypoints detected once."""
    return redrawn(checked(orb_keypoints(image, max(ORB_POOL_SIZE, n), margin, orb_detector), "ORBrand"), n, rng)


def register_keypoint_samplers(detector: str) -> None:
    """Register the samplers of a detector of DETECTORS: ``<detector>``, the N strongest distinct
    keypoint pixels of one detection of up to ORB_POOL_SIZE, fixed; and ``<detector>rand``, N
    drawn each iteration from that pool."""
    def strongest(image, n, rng, margin):
        return fixed(checked(detector_keypoints(image, detector, max(ORB_POOL_SIZE, n), margin), detector)[:n].copy())

    def redrawn_from_pool(image, n, rng, margin):
        pool = detector_keypoints(image, detector, max(ORB_POOL_SIZE, n), margin)
        return redrawn(checked(pool, f"{detector}rand"), n, rng)

    strongest.__doc__ = f"The N strongest distinct {detector} keypoint pixels, fixed."
    redrawn_from_pool.__doc__ = f"N drawn each iteration from a pool of up to ORB_POOL_SIZE {detector} keypoints."
    register(detector)(strongest)
    register(f"{detector}rand")(redrawn_from_pool)


for _detector in DETECTORS:  # SIFT (the paper draws it in its likelihood figure), GFTT, FAST, AKAZE
    register_keypoint_samplers(_detector)
del _detector


def register_region_samplers(name: str, pool, what: str) -> None:
    """Register ``<name>``, N pixels drawn once from ``pool(image, margin)`` (m, 2), fixed, and
    ``<name>rand``, N drawn from it each iteration; ``what`` names the pool in their docstrings."""
    def drawn_once(image, n, rng, margin):
        return fixed(choose(checked(pool(image, margin), name), n, rng))

    def drawn_each_iteration(image, n, rng, margin):
        return redrawn(checked(pool(image, margin), f"{name}rand"), n, rng)

    drawn_once.__doc__ = f"N pixels drawn once from {what}, fixed."
    drawn_each_iteration.__doc__ = f"N pixels drawn each iteration from {what}."
    register(name)(drawn_once)
    register(f"{name}rand")(drawn_each_iteration)


register_region_samplers("MSER", mser_pixels, "the pixels inside MSER regions")
register_region_samplers("Canny", edge_pixels, "the Canny edge pixels")


# ---- patches ----------------------------------------------------------------------------------

PATCH_OFFSETS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(9, 2)


def patch_centres(n_pixels: int) -> int:
    """Patch centres for a budget of ``n_pixels`` rendered pixels: ``round(n_pixels / 9)``, at least 1."""
    return max(1, round(n_pixels / 9))


def expand_patches(centres: np.ndarray) -> np.ndarray:
    """(c, 2) patch centres -> (c * 9, 2) pixels, each centre's 3x3 patch contiguous, row-major."""
    return (centres[:, None, :] + PATCH_OFFSETS[None]).reshape(-1, 2)
