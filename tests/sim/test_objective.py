"""The objective: one definition for the reward and the checkpoint cost, in both readings of its units."""

from __future__ import annotations

import numpy as np
import pytest

from sim.env import RebalanceVectorEnv
from sim.objective import Objective
from sim.runner import run_episodes
from sim.arrivals import episode_seed_sequence, sample_episode
from sim.policies.maxweight import MaxWeight
from tests.scenarios import line_scenario, random_scenario
from tests import params as P


def test_known_answers_by_hand():
    sc = line_scenario([[0, 10, 20], [10, 0, 10], [20, 10, 0]], fleet=6, lam=0.3)
    # d = t / 100: row sums 0.3, 0.2, 0.3 miles; lambda uniform, so each zone's arrival share is 1/3.
    miles = Objective.for_scenario(sc, alpha=10.0, interval_s=100)
    assert miles.reward(np.array([4.0]), np.array([1.5]))[0] == pytest.approx(-4.0 - 15.0)
    assert miles.episode_cost(3600.0, 2.0) == pytest.approx(36.0 + 20.0)
    authors = Objective.for_scenario(sc, 10.0, 100, evmt_unit="max_row_sum", queue_weights="arrival_share")
    assert authors.evmt_unit_miles == pytest.approx(0.3)
    np.testing.assert_allclose(authors.queue_weights, [1 / 3] * 3)
    assert authors.reward(np.array([4.0]), np.array([1.5]))[0] == pytest.approx(-4.0 - 10.0 * 1.5 / 0.3)
    with pytest.raises(ValueError, match="unknown reading"):
        Objective.for_scenario(sc, 1.0, 100, evmt_unit="km")


@pytest.mark.parametrize("reading", [("miles", "none"), ("max_row_sum", "arrival_share")])
def test_episode_rewards_sum_to_minus_the_checkpoint_cost(reading):
    """The env's rewards over an episode and Objective.episode_cost of the same run agree."""
    sc = random_scenario(4, n=5, fleet=30, max_tt=300, rate=0.3)
    evmt_unit, weights = reading
    env = RebalanceVectorEnv(2, scenario=sc, fleet=30, alpha=3.0, neighbors=2, horizon_s=2000,
                             evmt_unit=evmt_unit, queue_weights=weights)
    env.reset(seed=5)
    total = np.zeros(2)
    rng = np.random.default_rng(0)
    for _ in range(20):
        _, _, _, trunc, info = env.step(rng.integers(0, 3, size=(2, sc.n)))
        total += env.enc.reward(info["queue"], info["evmt"])
        if trunc.any():
            ep = info["episode"]
            break
    obj = env.enc.objective
    for b in range(2):
        wait_s = ep["weighted_wait_s"][b] if obj.weighted else ep["total_wait_min"][b] * 60.0
        assert wait_s > 0
        assert -total[b] == pytest.approx(obj.episode_cost(wait_s, ep["evmt_miles"][b]), rel=1e-9)
        assert ep["r"][b] == pytest.approx(total[b], rel=1e-12)


def test_weighted_queue_area_is_the_weighted_sum_of_waits():
    """With queue weights the core also keeps sum_t sum_i w_i q_i; uniform weights 1 give the total wait."""
    sc = random_scenario(6, n=4, fleet=20, max_tt=200, rate=0.4)
    arr = [sample_episode(sc.lam, 3000, episode_seed_sequence(1, e)) for e in range(2)]
    pol = MaxWeight(sc, P.policy_config(neighbors=2))
    plain = run_episodes(sc, pol, arr, 3000, 100)
    ones = run_episodes(sc, pol, arr, 3000, 100, queue_weights=np.ones(sc.n))
    half = run_episodes(sc, pol, arr, 3000, 100, queue_weights=np.full(sc.n, 0.5))
    for a, b, c in zip(plain, ones, half):
        assert a.weighted_wait_s == 0.0
        assert b.weighted_wait_s == a.total_wait_s and b.scalars() == a.scalars()
        assert c.weighted_wait_s == pytest.approx(0.5 * a.total_wait_s)
