"""CPU seconds a query view's candidate pool takes to detect, per sampler family and scene: what a
launch's worker pays once per view (and margin) before its first trial there, which the dry run's
calibration pays in its warm-ups.

    python benchmarks/bench_pools.py --data-root ../shared/datasets [--datasets lego fern] [--views 5]

Each pool is detected uncached (the function under ``cached_pool``) on the first ``--views`` test
views, with a margin of 1 (patch mode's); the median over views is printed. ``MSER by np.unique``
is the pool's definition computed the slow way (np.unique over the regions' overlapping pixels),
for the ratio to ``mser_pixels``'s mask.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np

from nerfloc_core.datasets import load_dataset
from nerfloc_core.localise.samplers import (MSER_MAX_AREA, MSER_MIN_AREA, MSER_REFERENCE_AREA, ORB_POOL_SIZE,
                                            edge_pixels, grey, mser_pixels, orb_keypoints)

FORMATS = {"lego": "blender", "fern": "llff"}


def mser_by_unique(image: np.ndarray, margin: int) -> np.ndarray:
    """The MSER pool by np.unique over the regions' pixels: (m, 2)."""
    scale = min(1.0, image.shape[0] * image.shape[1] / MSER_REFERENCE_AREA)
    mser = cv2.MSER_create(min_area=max(1, round(MSER_MIN_AREA * scale)), max_area=round(MSER_MAX_AREA * scale))
    regions, _ = mser.detectRegions(grey(image))
    pixels = np.unique(np.concatenate(regions)[:, ::-1].astype(np.int64), axis=0)
    keep = (pixels >= margin).all(1) & (pixels[:, 0] < image.shape[0] - margin) & (pixels[:, 1] < image.shape[1] - margin)
    return pixels[keep]


POOLS = {
    "MSER (mser_pixels)": lambda image: mser_pixels.__wrapped__(image, 1),
    "MSER by np.unique": lambda image: mser_by_unique(image, 1),
    "ORB (orb_keypoints)": lambda image: orb_keypoints.__wrapped__(image, ORB_POOL_SIZE, 1),
    "Canny (edge_pixels)": lambda image: edge_pixels.__wrapped__(image, 1),
}


def seconds(function, image: np.ndarray) -> float:
    start = time.thread_time()
    function(image)
    return time.thread_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--datasets", nargs="+", default=["lego", "fern"], choices=sorted(FORMATS))
    parser.add_argument("--views", type=int, default=5)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    for name in args.datasets:
        views = load_dataset(name, FORMATS[name], args.data_root).images["test"][:args.views]
        images = [(np.clip(np.asarray(v), 0, 1) * 255).astype(np.uint8) for v in views]
        assert all(np.array_equal(mser_pixels.__wrapped__(i, 1), mser_by_unique(i, 1)) for i in images)
        times = {pool: statistics.median(seconds(f, i) for i in images) for pool, f in POOLS.items()}
        print(f"{name} ({images[0].shape[1]}x{images[0].shape[0]}, {len(images)} views, median CPU s a view):")
        for pool, value in times.items():
            print(f"  {pool:22s} {value:.4f}")
        print(f"  MSER: np.unique / mask = {times['MSER by np.unique'] / times['MSER (mser_pixels)']:.1f}x "
              "(identical pools)")


if __name__ == "__main__":
    main()
