"""Across-seed statistics (sim/evaluation/across_seeds.py): known answers by hand, and properties of the intervals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.evaluation import across_seeds as seeds
from sim.seeds import training_seeds


def test_training_seeds_start_at_the_top_level_seed():
    assert training_seeds(0, 3) == [0, 1, 2]
    assert training_seeds(7, 1) == [7]


def test_probability_of_improvement_known_answers():
    # One seed, scores 1, 2, 3 against a baseline of 2, 2, 2: of the 9 pairs, 3 are below (1 < 2),
    # 3 are ties (count one half) and 3 above: (3 + 1.5) / 9.
    assert seeds.prob_improvement(np.array([[1.0, 2.0, 3.0]]), np.array([2.0, 2.0, 2.0])) == pytest.approx(0.5)
    # Two seeds: one always below the baseline (1), one always above (0); the mean over seeds.
    x = np.array([[1.0, 1.0], [3.0, 3.0]])
    assert seeds.prob_improvement(x, np.array([2.0, 2.0])) == pytest.approx(0.5)
    assert seeds.prob_improvement(np.array([[0.0, 0.5]]), np.array([1.0, 2.0])) == pytest.approx(1.0)


def test_iqm_mean_and_paired_difference_known_answers():
    # Scores 1..8 over 2 seeds x 4 episodes: the IQM drops the lowest and highest quarter, mean of 3..6.
    x = np.arange(1.0, 9.0).reshape(2, 4)
    base = np.full(4, 10.0)
    out = seeds.across_seeds({k: x for k in seeds.KEYS}, {k: base for k in seeds.KEYS}, [0, 1])
    assert out["iqm"]["total_wait_min"] == pytest.approx(4.5)
    assert out["mean"]["evmt_miles"] == pytest.approx(4.5)
    assert out["vs_baseline"]["avg_wait_min"]["mean"] == pytest.approx(4.5 - 10.0)
    lo, hi = out["vs_baseline"]["avg_wait_min"]["ci95"]
    assert lo <= -5.5 <= hi < 0  # every score is below the baseline: the interval lies below zero
    assert out["beats_baseline"] == {"total_wait_min": True, "evmt_miles": True, "both": True}
    assert out["prob_improvement"]["total_wait_min"] == 1.0
    assert out["seeds"] == [0, 1] and out["episodes"] == 4


def test_a_policy_worse_than_the_baseline_is_not_said_to_beat_it():
    x = np.array([[11.0, 12.0, 13.0], [12.0, 12.5, 14.0]])
    out = seeds.across_seeds({k: x for k in seeds.KEYS}, {k: np.array([10.0, 10.0, 10.0]) for k in seeds.KEYS}, [0, 1])
    assert out["beats_baseline"]["both"] is False and out["vs_baseline"]["total_wait_min"]["ci95"][0] > 0
    assert out["prob_improvement"]["evmt_miles"] == 0.0


def test_paired_differences_against_each_benchmark():
    x = np.array([[11.0, 12.0, 13.0], [12.0, 12.5, 14.0]])
    weak, strong = np.array([20.0, 21.0, 22.0]), np.array([1.0, 2.0, 3.0])
    out = seeds.across_seeds({k: x for k in seeds.KEYS}, {k: weak for k in seeds.KEYS}, [0, 1],
                             {"Weak": {k: weak for k in seeds.KEYS}, "Strong": {k: strong for k in seeds.KEYS}})
    vs = out["vs_policies"]
    # by hand: the mean of x is 74.5 / 6; the differences' means are that less 21 and less 2
    assert vs["Weak"]["total_wait_min"]["mean"] == pytest.approx(74.5 / 6 - 21.0)
    assert vs["Strong"]["evmt_miles"]["mean"] == pytest.approx(74.5 / 6 - 2.0)
    assert vs["Weak"]["beats"]["both"] is True and vs["Strong"]["beats"]["both"] is False
    assert vs["Strong"]["total_wait_min"]["ci95"][0] > 0  # worse than the strong one on every pair
    assert vs["Weak"]["avg_wait_min"] == out["vs_baseline"]["avg_wait_min"]  # the baseline, computed alike


def test_intervals_with_one_seed_and_with_constant_scores():
    assert seeds.ci_seeds(np.array([[1.0, 2.0, 3.0]])) is None  # one training run says nothing about another
    assert seeds.ci_seeds(np.array([[1.0, 3.0], [2.0, 2.0]])) == [2.0, 2.0]  # equal seed means: no spread
    assert seeds.ci_seeds_episodes(np.full((3, 4), 5.0)) == [5.0, 5.0]
    out = seeds.across_seeds({k: np.array([[1.0, 2.0]]) for k in seeds.KEYS}, None, [0])
    assert out["ci95_seeds"]["avg_wait_min"] is None and "vs_baseline" not in out


def test_intervals_are_deterministic():
    x = np.random.default_rng(3).gamma(2.0, size=(3, 10))
    assert seeds.ci_seeds_episodes(x) == seeds.ci_seeds_episodes(x.copy())
    assert seeds.ci_seeds(x) == seeds.ci_seeds(x.copy())


def test_the_two_way_interval_widens_with_episode_noise():
    # Seeds differ, episodes do not: resampling episodes adds nothing. Add episode noise: wider.
    rows = np.array([[1.0] * 10, [2.0] * 10, [3.0] * 10])
    noisy = rows + np.random.default_rng(0).normal(0.0, 1.0, size=(1, 10))
    a, b = seeds.ci_seeds_episodes(rows), seeds.ci_seeds_episodes(noisy)
    assert a[0] < 2.0 < a[1]
    assert b[1] - b[0] > a[1] - a[0]


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 5), st.integers(2, 8), st.integers(0, 2**31 - 1))
def test_intervals_contain_the_estimate_and_lie_within_the_data(s, e, seed):
    x = np.random.default_rng(seed).exponential(3.0, size=(s, e))
    m = x.mean()
    for ci in (seeds.ci_seeds(x), seeds.ci_seeds_episodes(x)):
        assert ci is not None
        lo, hi = ci
        assert x.min() - 1e-6 <= lo <= m + 1e-6 and m - 1e-6 <= hi <= x.max() + 1e-6
    p = seeds.prob_improvement(x, np.random.default_rng(seed + 1).exponential(3.0, size=e))
    assert 0.0 <= p <= 1.0
