"""The sum tree against brute force: totals, minima and prefix-sum search."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from colloidnav.services.replay.sumtree import SumTree

priorities = st.lists(st.floats(0.0, 100.0, allow_nan=False), min_size=1, max_size=70)


@settings(max_examples=150, deadline=None)
@given(
    priorities,
    st.lists(st.tuples(st.integers(0, 69), st.floats(0.0, 100.0)), max_size=40),
    st.lists(st.floats(0.0, 1.0, exclude_max=True), min_size=1, max_size=30),
)
def test_tree_matches_brute_force(values, updates, fractions):
    tree = SumTree(len(values))
    leaf = np.array(values, dtype=np.float64)
    tree.set(np.arange(len(values)), leaf)
    for index, value in updates:
        if index < len(values):
            tree.set(np.array([index]), np.array([value]))
            leaf[index] = value
    np.testing.assert_allclose(tree.total, leaf.sum(), rtol=1e-9, atol=1e-9)
    assert tree.min == leaf.min()
    np.testing.assert_array_equal(tree.leaf_values(), leaf)
    if leaf.sum() <= 0:
        return
    mass = np.array(fractions) * leaf.sum()
    found = tree.find(mass)
    # Brute force: the first leaf whose cumulative sum exceeds the mass.
    cumulative = np.cumsum(leaf)
    expected = np.minimum(np.searchsorted(cumulative, mass, side="right"), len(leaf) - 1)
    for m, f, e in zip(mass, found, expected, strict=True):
        assert leaf[f] > 0, "search must never land on an empty leaf"
        if f != e:  # only rounding at an interval boundary may differ
            assert abs(cumulative[min(f, e)] - m) < 1e-6 * max(1.0, leaf.sum())


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 63), min_size=1, max_size=100), st.integers(0, 2**31))
def test_batched_set_with_duplicates_equals_sequential_sets(indices, seed):
    rng = np.random.default_rng(seed)
    values = rng.random(len(indices))
    batched, sequential = SumTree(64), SumTree(64)
    batched.set(np.array(indices), values)
    for i, v in zip(indices, values, strict=True):
        sequential.set(np.array([i]), np.array([v]))
    # With duplicate indices the last value wins, exactly as with one-by-one updates.
    np.testing.assert_array_equal(batched.leaf_values(), sequential.leaf_values())
    np.testing.assert_allclose(batched.total, sequential.total)


def test_sampling_frequencies_follow_priorities():
    tree = SumTree(5)
    p = np.array([1.0, 0.0, 3.0, 6.0, 0.0])
    tree.set(np.arange(5), p)
    draws = np.concatenate([tree.sample(1000, np.random.default_rng(s)) for s in range(20)])
    freq = np.bincount(draws, minlength=5) / len(draws)
    np.testing.assert_allclose(freq, p / p.sum(), atol=0.01)
    assert freq[1] == 0 and freq[4] == 0
