import numpy as np

from nerfloc_core.resamplers import cem, circular_mean_std, elite_count, pick_and_perturb


def test_circular_mean_across_the_wrap():
    mean, std = circular_mean_std(np.array([170.0, -170.0, 180.0, -180.0]))
    assert abs(abs(mean) - 180.0) < 1e-9
    assert abs(std - np.sqrt(50.0)) < 1e-9  # deviations 10, 10, 0, 0
    mean, std = circular_mean_std(np.array([10.0, 20.0, 30.0]))
    assert abs(mean - 20.0) < 1e-9 and abs(std - np.sqrt(200 / 3)) < 1e-9


def test_cem_fits_the_elite_only():
    rng = np.random.default_rng(0)
    particles = np.stack([rng.uniform(-180, 180, 100), rng.uniform(-80, -10, 100), np.full(100, 4.0)], -1)
    particles[:10] = [[175.0, -30.0, 4.0], [-175.0, -32.0, 4.0]] * 5  # the elite straddles +-180
    weights = np.concatenate([np.full(10, 0.9), np.full(90, 0.1)])
    assert elite_count(100, 0.1) == 10 and elite_count(5, 0.1) == 2
    new = cem(particles, weights, elite_fraction=0.1, rng=rng)
    assert new.shape == (100, 3)
    assert np.all(np.abs(np.abs(new[:, 0]) - 180) < 30)  # near the wrap, not near 0
    assert abs(new[:, 1].mean() + 31.0) < 0.5
    np.testing.assert_allclose(new[:, 2], 4.0)
    # only the ranking matters
    again = cem(particles, weights ** 7, 0.1, np.random.default_rng(5))
    same = cem(particles, weights, 0.1, np.random.default_rng(5))
    np.testing.assert_array_equal(again, same)


def test_pick_and_perturb_keeps_best_third():
    poses = np.repeat(np.eye(4)[None], 9, axis=0)
    poses[:, 0, 3] = np.arange(9)
    weights = np.array([0.1, 0.9, 0.2, 0.8, 0.3, 0.7, 0.0, 0.5, 0.4])
    new = pick_and_perturb(poses, weights, 1 / 3, rotation_deg=1.0, translation=0.01, rng=np.random.default_rng(0))
    assert new.shape == (9, 4, 4)
    np.testing.assert_array_equal(new[:3, 0, 3], [1, 3, 5])  # kept, best first
    np.testing.assert_allclose(new[3:, 0, 3], [1, 3, 5, 1, 3, 5], atol=0.05)  # perturbed kept poses in turn
    assert not np.allclose(new[3:], new[[0, 1, 2, 0, 1, 2]])


def test_weighted_cem_fits_the_weight_averaged_elite_and_a_floor_keeps_it_open():
    particles = np.array([[10.0, -20.0, 4.0], [20.0, -30.0, 5.0], [90.0, 0.0, 9.0], [-90.0, 10.0, 1.0]])
    weights = np.array([0.75, 0.25, 0.01, 0.0])
    rng = lambda: np.random.default_rng(1)  # noqa: E731
    plain = cem(particles, weights, elite_fraction=0.5, rng=rng())
    weighted = cem(particles, weights, elite_fraction=0.5, rng=rng(), weighted=True)
    # elite = the first two; equal weights put the mean half way, 3:1 weights a quarter of the way
    draws = np.random.default_rng(1).standard_normal((4, 3))
    np.testing.assert_allclose(plain[:, 1], -25.0 + 5.0 * draws[:, 1])
    np.testing.assert_allclose(weighted[:, 1], -22.5 + np.sqrt(0.75 * 2.5 ** 2 + 0.25 * 7.5 ** 2) * draws[:, 1])
    floored = cem(particles, weights, 0.5, rng(), min_std=(0.0, 40.0, 0.0))
    np.testing.assert_allclose(floored[:, 1], np.clip(-25.0 + 40.0 * draws[:, 1], -90, 90))
    # weights that all underflow to 0 count equally
    np.testing.assert_allclose(cem(particles, np.array([1e-300, 1e-301, 0.0, 0.0]) * 0, 0.5, rng(), weighted=True)[:, 2],
                               cem(particles, np.zeros(4), 0.5, rng())[:, 2])


def test_weighted_pick_and_perturb_draws_parents_in_proportion_to_their_weights():
    poses = np.repeat(np.eye(4)[None], 300, axis=0)
    poses[:, 0, 3] = np.arange(300)
    weights = np.zeros(300)
    weights[[0, 1]] = [0.9, 0.1]
    weights[2:100] = 1e-12  # kept (the best third) but with almost no weight
    new = pick_and_perturb(poses, weights, 1 / 3, 0.0, 0.0, np.random.default_rng(0), weighted=True)
    children = new[100:, 0, 3]
    assert set(np.unique(children)) <= {0.0, 1.0}
    assert 0.8 < np.mean(children == 0.0) < 0.97
