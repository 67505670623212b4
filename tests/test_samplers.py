import cv2
import numpy as np
import pytest

from nerfloc_core.localise.samplers import (ORB_POOL_SIZE, SAMPLERS, detector_keypoints, edge_pixels, expand_patches, make_sampler,
                                   mser_pixels, orb_keypoints, patch_centres, register)


def checker_and_disc(size: int = 96, cell: int = 8) -> np.ndarray:
    """A checkerboard in the top-left quarter (corners) and a flat dark disc (a stable region) on grey."""
    image = np.full((size, size, 3), 170, np.uint8)
    cells = (np.add.outer(np.arange(size // 2) // cell, np.arange(size // 2) // cell) % 2).astype(bool)
    image[:size // 2, :size // 2][cells] = 20
    image[:size // 2, :size // 2][~cells] = 240
    cv2.circle(image, (3 * size // 4, 3 * size // 4), size // 6, (40, 60, 120), -1)
    return image


def draws(name, image, n, margin=0, times=3, seed=0):
    draw = make_sampler(name, image, n, np.random.default_rng(seed), margin)
    return [draw() for _ in range(times)]


def distinct(pixels):
    return len(np.unique(pixels, axis=0)) == len(pixels)


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_every_sampler_gives_distinct_pixels_in_bounds(name):
    image = checker_and_disc()
    for pixels in draws(name, image, 40, margin=1):
        assert pixels.dtype == np.int64 and pixels.shape[1] == 2 and 0 < len(pixels) <= 40
        assert distinct(pixels)
        assert pixels.min() >= 1 and pixels.max() <= image.shape[0] - 2


@pytest.mark.parametrize("name, redrawn", [("rand", True), ("randfix", False), ("ORB", False), ("ORBrand", True),
                                           ("MSER", False), ("MSERrand", True),
                                           ("GFTT", False), ("GFTTrand", True), ("Canny", False), ("Cannyrand", True)])
def test_fixed_and_redrawn_samplers(name, redrawn):
    first, second, _ = draws(name, checker_and_disc(), 30)
    assert len(first) == 30
    assert (not np.array_equal(first, second)) == redrawn


def test_orb_finds_corners_and_mser_finds_flat_regions():
    size = 200  # the size OpenCV's MSER area limits are used unscaled at
    image = checker_and_disc(size, cell=6)  # cells under MSER's 60-pixel minimum region
    gradient = np.hypot(*np.gradient(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(float)))
    orb = orb_keypoints(image, 50, 0)
    mser = mser_pixels(image, 0)
    near_edges = cv2.dilate((gradient > 0).astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    assert len(orb) > 10 and near_edges[orb[:, 0], orb[:, 1]].all()
    assert (orb.max(axis=1) < size // 2).sum() > len(orb) / 2  # most on the checkerboard's corners
    on_edges = lambda pixels: (gradient[pixels[:, 0], pixels[:, 1]] > 0).mean()
    assert on_edges(mser) < 0.5 * on_edges(orb)
    # the disc's interior is one of the MSER regions
    assert any((row, col) == (3 * size // 4, 3 * size // 4) for row, col in mser)


@pytest.mark.parametrize("size", [96, 200])
def test_mser_area_limits_keep_a_large_flat_background_out_at_any_size(size):
    """The grey background covers ~70% of the frame: too large to be a region at either size."""
    image = checker_and_disc(size)
    background = np.zeros(image.shape[:2], bool)
    background[(image == 170).all(-1)] = True
    pool = mser_pixels(image, 0)
    assert background[pool[:, 0], pool[:, 1]].mean() < 0.05
    assert len(pool) < 0.5 * size * size


def test_orb_takes_the_strongest_distinct_pixels_of_the_pool():
    image = checker_and_disc()
    pool = orb_keypoints(image, ORB_POOL_SIZE, 0)
    assert len(pool) > 40 and distinct(pool)
    np.testing.assert_array_equal(draws("ORB", image, 40, times=1)[0], pool[:40])
    assert {tuple(p) for p in draws("ORBrand", image, 40, times=1)[0]} <= {tuple(p) for p in pool}


def test_fewer_candidates_than_asked_uses_the_whole_pool_every_time():
    image = checker_and_disc()
    pool = orb_keypoints(image, 5000, 0)
    assert len(pool) < 1000
    for name in ("ORB", "ORBrand"):
        for pixels in draws(name, image, 1000):
            assert len(pixels) == len(pool)
            assert {tuple(p) for p in pixels} == {tuple(p) for p in pool}


def test_empty_pool_raises():
    flat = np.full((64, 64, 3), 128, np.uint8)
    for name in ("ORB", "ORBrand"):
        with pytest.raises(ValueError, match="no candidate pixels"):
            make_sampler(name, flat, 10, np.random.default_rng(0))
    # a flat image is one region larger than MSER's area limit: no MSER candidates either
    for name in ("MSER", "MSERrand"):
        with pytest.raises(ValueError, match="no candidate pixels"):
            make_sampler(name, flat, 10, np.random.default_rng(0))
    for name in ("rand", "randfix"):
        assert len(make_sampler(name, flat, 10, np.random.default_rng(0))()) == 10


def test_same_seed_same_pixels():
    image = checker_and_disc()
    for name in SAMPLERS:
        np.testing.assert_array_equal(draws(name, image, 25, seed=3)[2], draws(name, image, 25, seed=3)[2])


def test_patches_fit_the_budget():
    assert [patch_centres(n) for n in (9, 100, 500, 1000)] == [1, 11, 56, 111]
    for n in (100, 500, 1000):
        assert abs(patch_centres(n) * 9 - n) <= 0.01 * n
    patch = expand_patches(np.array([[5, 7]]))
    assert patch.tolist() == [[4, 6], [4, 7], [4, 8], [5, 6], [5, 7], [5, 8], [6, 6], [6, 7], [6, 8]]


def test_adding_a_sampler_is_one_function():
    @register("centre")
    def centre(image, n, rng, margin):
        pixels = np.array([[image.shape[0] // 2, image.shape[1] // 2]])
        return lambda: pixels

    try:
        assert make_sampler("centre", checker_and_disc(), 5, np.random.default_rng(0))().tolist() == [[48, 48]]
    finally:
        del SAMPLERS["centre"]


def test_a_views_detections_are_made_once_per_process_and_follow_its_content(monkeypatch):
    from nerfloc_core.localise import samplers

    image = np.random.default_rng(3).integers(0, 255, (64, 80, 3), dtype=np.uint8)
    first = samplers.mser_pixels(image, 0)
    assert samplers.mser_pixels(image.copy(), 0) is first  # same content: the cached pool
    assert not first.flags.writeable
    changed = image.copy()
    changed[10:30, 10:30] = 0
    assert samplers.mser_pixels(changed, 0) is not first
    assert samplers.mser_pixels(image, 1) is not first  # another margin, another pool
    draws = [make_sampler("ORB", image, 20, np.random.default_rng(0))() for _ in range(2)]
    draws[0][0, 0] = -1  # the caller's pixels are its own: the cached pool is untouched
    assert make_sampler("ORB", image, 20, np.random.default_rng(0))()[0, 0] != -1


def test_the_orb_detector_setting_chooses_opencvs_defaults_or_the_strongest_of_a_large_detection():
    image = np.random.default_rng(4).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    strongest = make_sampler("ORB", image, 50, np.random.default_rng(0))()
    opencv = make_sampler("ORB", image, 50, np.random.default_rng(0), orb_detector="opencv")()
    keypoints = cv2.ORB_create(nfeatures=50).detect(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), None)
    expected = {(round(k.pt[1]), round(k.pt[0])) for k in keypoints}
    assert {tuple(p) for p in opencv} == expected
    assert {tuple(p) for p in strongest} != expected
    # OpenCV's defaults keep 31 pixels from the border; the low-threshold detection comes closer
    assert opencv.min() >= 15 and strongest.min() < 15
    assert make_sampler("rand", image, 5, np.random.default_rng(0), orb_detector="opencv")().shape == (5, 2)


def corners_and_edges(size: int = 96) -> np.ndarray:
    """Dark squares on white (sixteen sharp L corners, straight edges between them)."""
    image = np.full((size, size, 3), 255, np.uint8)
    for top in (12, 56):
        for left in (12, 56):
            image[top:top + 28, left:left + 28] = 30
    return image


@pytest.mark.parametrize("detector", ["SIFT", "GFTT", "FAST"])
def test_keypoint_samplers_take_the_strongest_distinct_pixels_of_their_detector(detector):
    image = checker_and_disc()
    pool = detector_keypoints(image, detector, ORB_POOL_SIZE, 0)
    assert len(pool) >= 8 and distinct(pool)
    n = min(20, len(pool) - 2)
    np.testing.assert_array_equal(draws(detector, image, n, times=1)[0], pool[:n])
    drawn = {tuple(p) for pixels in draws(f"{detector}rand", image, n) for p in pixels}
    assert drawn <= {tuple(p) for p in pool} and len(drawn) > n  # redrawn from the whole pool


@pytest.mark.parametrize("detector", ["GFTT", "FAST"])
def test_corner_detectors_find_the_squares_corners(detector):
    # slightly blurred as a camera would (FAST's non-maximum suppression keeps none of a tie of
    # equal scores, and a perfectly sharp synthetic corner is one)
    image = cv2.GaussianBlur(corners_and_edges(), (5, 5), 1.0)
    pool = detector_keypoints(image, detector, ORB_POOL_SIZE, 0)
    corners = np.array([(r, c) for top in (12, 56) for left in (12, 56)
                        for r in (top, top + 27) for c in (left, left + 27)])
    distance = np.abs(pool[:, None, :] - corners[None]).max(-1)  # (pool, corner) chessboard distance
    assert (distance.min(1) <= 3).all()  # every keypoint at a corner ...
    assert (distance.min(0) <= 3).sum() >= 12  # ... and most corners found


def dark_blobs(size: int = 200, radius: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A white image with a 3x3 lattice of dark discs, slightly blurred; and the discs' centres (9, 2)."""
    image = np.full((size, size, 3), 255, np.uint8)
    lattice = np.linspace(0.3 * size, 0.7 * size, 3).round().astype(int)
    centres = np.array([(r, c) for r in lattice for c in lattice])
    for r, c in centres:
        cv2.circle(image, (int(c), int(r)), radius, (30, 30, 30), -1)
    return cv2.GaussianBlur(image, (5, 5), 1.0), centres


def test_akaze_finds_every_blob_centre_strongest_first():
    image, centres = dark_blobs()
    pool = detector_keypoints(image, "AKAZE", ORB_POOL_SIZE, 0)
    assert distinct(pool)
    strongest = {tuple(p) for p in pool[:9]}
    assert strongest == {tuple(c) for c in centres}  # the nine strongest are the discs' centres
    np.testing.assert_array_equal(draws("AKAZE", image, 9, times=1)[0], pool[:9])
    drawn = {tuple(p) for pixels in draws("AKAZErand", image, 9) for p in pixels}
    assert drawn <= {tuple(p) for p in pool} and len(drawn) > 9  # redrawn from the whole pool


def test_the_edge_sampler_draws_edge_pixels_only():
    image = corners_and_edges()
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(int)
    pool = edge_pixels(image, 1)
    assert len(pool) > 4 * 4 * 20 and distinct(pool) and pool.min() >= 1 and pool.max() <= 94
    window = np.array([np.ptp(grey[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]) for r, c in pool])
    assert (window > 100).all()  # each beside a dark/white step
    for pixels in draws("Cannyrand", image, 50):
        assert {tuple(p) for p in pixels} <= {tuple(p) for p in pool}
    with pytest.raises(ValueError, match="'Canny' found no candidate pixels"):
        make_sampler("Canny", np.full((32, 32, 3), 90, np.uint8), 10, np.random.default_rng(0))


@pytest.mark.parametrize("dataset, format, view", [("lego", "blender", 0), ("lego", "blender", 7), ("fern", "llff", 1)])
def test_mser_pool_is_every_distinct_region_pixel_row_major(data_root, dataset, format, view):
    """The pool equals its definition, computed the slow way (np.unique over the regions' pixels),
    on real query views; mser_pixels marks them in a mask instead (100x faster here)."""
    from nerfloc_core.datasets import load_dataset
    from nerfloc_core.localise.samplers import MSER_MAX_AREA, MSER_MIN_AREA, MSER_REFERENCE_AREA, grey

    image = load_dataset(dataset, format, data_root).images["test"][view]
    image = (np.clip(np.asarray(image), 0, 1) * 255).astype(np.uint8)
    scale = min(1.0, image.shape[0] * image.shape[1] / MSER_REFERENCE_AREA)
    mser = cv2.MSER_create(min_area=max(1, round(MSER_MIN_AREA * scale)), max_area=round(MSER_MAX_AREA * scale))
    regions, _ = mser.detectRegions(grey(image))
    expected = np.unique(np.concatenate(regions)[:, ::-1].astype(np.int64), axis=0)
    margin = 1
    expected = expected[(expected >= margin).all(1) & (expected[:, 0] < image.shape[0] - margin)
                        & (expected[:, 1] < image.shape[1] - margin)]
    found = mser_pixels.__wrapped__(image, margin)
    assert found.dtype == np.int64 and np.array_equal(found, expected)
