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
