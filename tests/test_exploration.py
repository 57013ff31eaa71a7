import numpy as np

from colloidnav.services.actor.exploration import curriculum_range, epsilon_greedy, ladder_epsilons


def test_ladder_matches_ape_x_formula_and_spans_rates_for_one_actor():
    eps = ladder_epsilons(0.4, 7.0, 256, 32, actor_id=0)
    rungs = np.arange(0, 256, 8)
    np.testing.assert_allclose(eps, 0.4 ** (1 + 7.0 * rungs / 255))
    # A single actor explores from eps = 0.4 down to almost greedy.
    assert eps.max() == 0.4 and eps.min() < 1e-3


def test_actors_interleave_on_the_shared_ladder():
    a = ladder_epsilons(0.4, 7.0, 256, 32, actor_id=0)
    b = ladder_epsilons(0.4, 7.0, 256, 32, actor_id=1)
    assert len(np.intersect1d(a, b)) < 4
    assert np.all((b <= 0.4) & (b > 0))


def test_epsilon_greedy_explores_at_each_particles_rate():
    rng = np.random.default_rng(0)
    greedy = np.zeros(4, dtype=np.int64)
    eps = np.array([0.0, 0.2, 0.6, 1.0])
    flips = np.mean([epsilon_greedy(greedy, eps, rng) for _ in range(5000)], axis=0)
    # Exploring picks a random action, so the non-greedy action appears eps / 2 of the time.
    np.testing.assert_allclose(flips, eps / 2, atol=0.03)


def test_curriculum_interpolates_and_clamps():
    assert curriculum_range(0.0, (5, 20), (10, 40)) == (5, 20)
    assert curriculum_range(0.5, (5, 20), (10, 40)) == (7.5, 30)
    assert curriculum_range(3.0, (5, 20), (10, 40)) == (10, 40)
