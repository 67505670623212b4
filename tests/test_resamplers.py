import numpy as np

from nerfloc_core.localise import TrialConfig
from nerfloc_core.localise.resamplers import (PAPER_RESAMPLER, RESAMPLERS, annealed, cem, cem_smoothed, circular_mean_std,
                                     elite_count, elite_gaussian, make_resampler, mcl, perturb_spherical,
                                     pick_and_perturb, population_gaussian, resamplers_for, systematic_indices)


def test_the_registry_names_each_resampler_with_its_own_settings_and_kinds():
    assert list(RESAMPLERS) == [PAPER_RESAMPLER, "mcl", "cem_smoothed"]  # the reports' order
    assert {name: list(r.settings) for name, r in RESAMPLERS.items()} == {
        "paper": [], "mcl": ["mcl_rotation_deg", "mcl_translation", "mcl_anneal"], "cem_smoothed": ["cem_smoothing"]}
    assert resamplers_for("object") == ["paper", "mcl", "cem_smoothed"] and resamplers_for("forward") == ["paper", "mcl"]
    config = TrialConfig(dataset="procedural")
    assert config.resampler == PAPER_RESAMPLER
    for resampler in RESAMPLERS.values():  # TrialConfig's defaults are the registry's
        assert {k: getattr(config, k) for k in resampler.settings} == resampler.settings


def test_a_config_gets_the_step_of_the_resampler_it_names():
    rng = np.random.default_rng(0)
    particles = np.stack([rng.uniform(-180, 180, 20), rng.uniform(-80, -10, 20), np.full(20, 4.0)], -1)
    weights = rng.random(20)
    expected = {  # iteration 3: MCL's noise annealed once
        "paper": lambda g: cem(particles, weights, 0.2, g),
        "mcl": lambda g: mcl(particles, weights, lambda chosen, h: perturb_spherical(chosen, 5.0 * 0.85, 0.1 * 0.85, h), g),
        "cem_smoothed": lambda g: cem_smoothed(particles, weights, population_gaussian(particles), 0.7, 0.2, g)[0],
    }
    for name in resamplers_for("object"):
        step = make_resampler(TrialConfig(dataset="procedural", resampler=name), "object")
        assert np.array_equal(step(particles, weights, 3, np.random.default_rng(1)), expected[name](np.random.default_rng(1)))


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


def test_systematic_resampling_copies_each_particle_in_proportion_to_its_weight():
    weights = np.array([0.5, 0.0, 0.25, 0.125, 0.125])
    for seed in range(20):
        counts = np.bincount(systematic_indices(weights, np.random.default_rng(seed)), minlength=5)
        # systematic resampling: each count is floor or ceil of n * w_i
        assert (np.abs(counts - 5 * weights) < 1).all() and counts.sum() == 5 and counts[1] == 0
    counts = np.bincount(systematic_indices(np.arange(100.0), np.random.default_rng(0)), minlength=100)
    assert counts[0] == 0 and (np.abs(counts - 100 * np.arange(100) / 4950) < 1).all()
    # weights that all underflow to 0 count equally
    assert sorted(systematic_indices(np.zeros(4), np.random.default_rng(0))) == [0, 1, 2, 3]


def test_mcl_resamples_by_weight_then_moves_every_particle():
    particles = np.array([[10.0, -20.0, 4.0], [100.0, -40.0, 4.0], [-100.0, -60.0, 4.0]])
    moved = mcl(particles, np.array([0.0, 1.0, 0.0]), lambda chosen, rng: chosen + 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(moved, [[101.0, -39.0, 5.0]] * 3)
    noisy = perturb_spherical(np.repeat(particles[1:2], 4000, 0), 2.0, 0.1, np.random.default_rng(0))
    np.testing.assert_allclose(noisy.std(0), [2.0, 2.0, 0.1], rtol=0.05)
    np.testing.assert_allclose(noisy.mean(0), particles[1], atol=0.1)
    assert annealed(5.0, 0.5, 2) == 5.0 and annealed(5.0, 0.5, 4) == 1.25


def test_smoothed_cem_blends_the_elites_gaussian_with_the_previous_one():
    rng = np.random.default_rng(3)
    particles = np.stack([rng.uniform(-180, 180, 60), rng.uniform(-80, -10, 60), rng.uniform(3, 5, 60)], -1)
    weights = rng.random(60)
    # alpha = 1 is plain CEM, draw for draw
    plain = cem(particles, weights, 0.2, np.random.default_rng(1))
    smoothed, gaussian = cem_smoothed(particles, weights, population_gaussian(particles), 1.0, 0.2,
                                      np.random.default_rng(1))
    np.testing.assert_allclose(smoothed, plain)
    np.testing.assert_allclose(gaussian[0], elite_gaussian(particles, weights, 0.2)[0])
    # alpha = 0.25: a quarter of the way from the previous mean (theta across +-180), variances blended
    previous = (np.array([170.0, -30.0, 4.0]), np.array([10.0, 20.0, 1.0]))
    elite_mean, elite_std = elite_gaussian(particles, weights, 0.2)
    _, (mean, std) = cem_smoothed(particles, weights, previous, 0.25, 0.2, np.random.default_rng(1))
    theta_step = (elite_mean[0] - 170.0 + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(mean, [(170.0 + 0.25 * theta_step + 180.0) % 360.0 - 180.0,
                                      -30.0 + 0.25 * (elite_mean[1] + 30.0), 4.0 + 0.25 * (elite_mean[2] - 4.0)])
    np.testing.assert_allclose(std ** 2, 0.25 * elite_std ** 2 + 0.75 * previous[1] ** 2)
