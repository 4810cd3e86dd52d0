"""Passenger arrivals: their law, their determinism and the common random numbers across policies."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sim.arrivals import (
    _alias_table,
    episode_seed_sequence,
    episode_streams,
    sample_arrivals,
    sample_episode,
)
from tests.scenarios import random_scenario


def test_same_seed_same_passengers_other_seed_other_passengers():
    lam = random_scenario(3).lam
    a = sample_episode(lam, 5000, episode_seed_sequence(7, 2))
    b = sample_episode(lam, 5000, episode_seed_sequence(7, 2))
    c = sample_episode(lam, 5000, episode_seed_sequence(7, 3))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert a.count != c.count or not np.array_equal(a.time, c.time)


def test_arrivals_use_their_own_stream():
    ss = episode_seed_sequence(0, 0)
    streams = episode_streams(ss)
    assert set(streams) == {"arrivals", "policy"}
    lam = random_scenario(3).lam
    direct = sample_arrivals(lam, 2000, streams["arrivals"])
    again = sample_episode(lam, 2000, episode_seed_sequence(0, 0))
    np.testing.assert_array_equal(direct.time, again.time)
    # drawing from the policy stream first changes nothing for the passengers
    s2 = episode_streams(episode_seed_sequence(0, 0))
    s2["policy"].random(1000)
    np.testing.assert_array_equal(sample_arrivals(lam, 2000, s2["arrivals"]).dest, direct.dest)


def test_arrivals_are_sorted_in_range_and_never_on_zero_rate_pairs():
    sc = random_scenario(5, n=6, rate=2.0)
    a = sample_episode(sc.lam, 3000, episode_seed_sequence(1, 0))
    assert (np.diff(a.time) >= 0).all() and a.time.min() >= 0 and a.time.max() < 3000
    assert (sc.lam[a.origin, a.dest] > 0).all()
    assert (a.origin != a.dest).all()


def test_alias_table_reproduces_the_probabilities_exactly():
    p = np.array([0.5, 0.0, 0.125, 0.25, 0.125])
    thresh, alias = _alias_table(p)
    K = len(p)
    recon = thresh / K
    for k in range(K):
        recon[alias[k]] += (1 - thresh[k]) / K
    np.testing.assert_allclose(recon, p, atol=1e-15)
    assert thresh[1] == 0.0  # a zero-probability cell always defers to its alias


def test_counts_per_pair_and_second_are_poisson():
    """Counts of each pair over many episodes: mean lambda_ij T, and per-second dispersion 1."""
    sc = random_scenario(11, n=3, rate=0.6)
    T, E = 4000, 60
    counts = np.zeros((E, 3, 3))
    per_second = np.zeros((E, T))
    for e in range(E):
        a = sample_episode(sc.lam, T, episode_seed_sequence(123, e))
        np.add.at(counts[e], (a.origin, a.dest), 1)
        np.add.at(per_second[e], a.time, 1)
    expected = sc.lam * T * E
    z = (counts.sum(axis=0) - expected) / np.sqrt(np.maximum(expected, 1))
    assert np.abs(z).max() < 5
    # Poisson: the total count of an episode is Poisson(Lambda T); per-second counts have var = mean.
    lam_total = sc.total_rate
    x = per_second.ravel()
    assert x.mean() == pytest.approx(lam_total, rel=0.02)
    assert x.var() / x.mean() == pytest.approx(1.0, abs=0.03)
    # P(0 arrivals in a second) = exp(-Lambda)
    assert (x == 0).mean() == pytest.approx(np.exp(-lam_total), abs=0.01)
    # Episode totals: a chi-square dispersion test of Poisson(Lambda T) does not reject at 0.1%.
    tot = counts.sum(axis=(1, 2))
    chi2 = ((tot - lam_total * T) ** 2 / (lam_total * T)).sum()
    assert stats.chi2.sf(chi2, E) > 1e-3


def test_paper_episode_draws_like_the_authors_simulator():
    """Known answer by hand on a 2-zone network: the legacy generator's uniforms, origin by origin."""
    from sim.arrivals import paper_episode

    lam = np.array([[0.0, 0.3], [0.1, 0.0]])
    a = paper_episode(lam, 50)
    rs = np.random.RandomState(0)
    expect = []
    for i in range(2):
        u = rs.uniform(0.0, 1.0, size=(50, 2))
        expect += [(t, i, j) for t in range(50) for j in range(2) if 1.0 - np.exp(-lam[i, j]) > u[t, j]]
    expect.sort()
    assert list(zip(a.time.tolist(), a.origin.tolist(), a.dest.tolist())) == expect
    assert a.count == len(expect) > 0
    again = paper_episode(lam, 50)
    assert np.array_equal(again.time, a.time) and np.array_equal(again.dest, a.dest)
