"""Passengers who ride their own (recorded) trip times instead of t_ij: the core by hand, the
invariants, equivalence with t_ij, and the replay option ``eval.replay_trip_time``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.arrivals import episode_seed_sequence, sample_episode
from sim.core import BatchSim
from sim.policies.maxweight import MaxWeight
from sim.policies.nopolicy import NoRebalancing
from sim.runner import run_episodes
from tests.scenarios import arrivals, line_scenario, random_scenario
from tests import params as P

TWO = [[0, 10], [10, 0]]


def _with_trips(rows, trips):
    a = arrivals(rows)
    return a._replace(trip_time=np.array(trips, np.int64))


def _run(sim: BatchSim):
    while not sim.done[0]:
        sim.step(np.zeros((1, sim.n, sim.n), np.int64))
        sim.check_invariants(0)
    return sim.result(0)


def test_hand_computed_episode_with_recorded_trip_times():
    # One vehicle at node 0; t_ij = 10. A (step 0, 0 -> 1) rides 3 s, B (step 5, 1 -> 0) 30 s, C (step 20,
    # 0 -> 1) 4 s. A reaches node 1 at 3, so B leaves at once (wait 0) and reaches node 0 at 35: C waits
    # 20 .. 35, 15 s. With t_ij A would arrive at 10, B wait 5 s and reach node 0 at 20, C wait 0.
    sc = line_scenario(TWO, fleet=1)
    rows = [(0, 0, 1), (5, 1, 0), (20, 0, 1)]
    sim = BatchSim(sc, 1, horizon_s=50, interval_s=10, max_trip_s=30)
    sim.load(0, _with_trips(rows, [3, 30, 4]))
    r = _run(sim)
    assert (r.arrivals, r.served, r.waiting_at_end) == (3, 3, 0)
    assert r.served_wait_s == 15 and r.total_wait_s == 15
    assert r.occupied_miles == pytest.approx(0.3)  # the miles of the pair, not of the ride
    # idle vehicles at each decision: none until C's ride ends at node 1 at step 39
    np.testing.assert_array_equal(r.samples_v, [[0, 0], [0, 0], [0, 0], [0, 0], [0, 1]])
    plain = BatchSim(sc, 1, horizon_s=50, interval_s=10)
    plain.load(0, arrivals(rows))
    r0 = _run(plain)
    assert r0.served_wait_s == 5 and r0.total_wait_s == 5


def test_a_trip_longer_than_the_ring_is_refused():
    sc = line_scenario(TWO, fleet=1)  # t_max 10: a ring of 16 steps
    sim = BatchSim(sc, 1, horizon_s=50, interval_s=10)
    with pytest.raises(ValueError, match="max_trip_s >= 30"):
        sim.load(0, _with_trips([(0, 0, 1)], [30]))
    with pytest.raises(ValueError, match=r"\[1, 15\]"):
        sim.load(0, _with_trips([(0, 0, 1)], [0]))
    with pytest.raises(ValueError, match="one number per passenger"):
        sim.load(0, _with_trips([(0, 0, 1), (1, 0, 1)], [3]))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(2, 5), fleet=st.integers(1, 30), max_trip=st.integers(1, 400))
def test_invariants_hold_with_random_trip_times(seed, n, fleet, max_trip):
    sc = random_scenario(seed, n=n, fleet=fleet, max_tt=60, rate=0.1)
    arr = sample_episode(sc, 2_000, episode_seed_sequence(seed, 0))
    trips = np.random.default_rng(seed).integers(1, max_trip + 1, arr.count)
    policy = MaxWeight(sc, P.policy_config(neighbors="all"))
    # run_episodes checks conservation, the ring and Little's law of every episode
    (r,) = run_episodes(sc, policy, [arr._replace(trip_time=trips)], 2_000, 100)
    assert r.arrivals == r.served + r.waiting_at_end


@pytest.mark.parametrize("policy", ["none", "maxweight"])
def test_trip_times_equal_to_t_ij_give_the_plain_episode(policy):
    sc = random_scenario(3, n=5, fleet=25, max_tt=90, rate=0.15)
    arr = [sample_episode(sc, 3_000, episode_seed_sequence(1, e)) for e in range(3)]
    own = [a._replace(trip_time=sc.tt[a.origin, a.dest]) for a in arr]
    cfg = P.policy_config(neighbors="all")
    make = (lambda: NoRebalancing(sc, cfg)) if policy == "none" else (lambda: MaxWeight(sc, cfg))
    for compiled in (True, False):
        a = run_episodes(sc, make(), arr, 3_000, 100, compiled=compiled)
        b = run_episodes(sc, make(), own, 3_000, 100, compiled=compiled)
        for x, y in zip(a, b):
            assert x.scalars() == y.scalars()
            np.testing.assert_array_equal(x.samples_v, y.samples_v)


# ------------------------------------------------------------------- eval.replay_trip_time
def test_replay_episodes_carry_the_recorded_trip_times_only_when_asked(tmp_path):
    from common.contracts import demand_model
    from sim.replay import evaluation_episodes
    from tests.sim.test_replay import model_with, recorded, scenario

    demand_model.write(model_with(recorded()), tmp_path / "m")
    sc = scenario()
    plain, info = evaluation_episodes(tmp_path / "m", sc, 200, None)
    assert info["trip_time"] == "model" and all(a.trip_time is None for a in plain)
    own, info = evaluation_episodes(tmp_path / "m", sc, 200, None, "recorded")
    # the known answer of tests/test_replay.py: the trips of days (3, 4), (4, 5) and (5, 3) December
    assert [a.trip_time.tolist() for a in own] == [[30, 41, 40, 60], [60, 70], [70, 30, 41, 40]]
    assert [a.time.tolist() for a in own] == [a.time.tolist() for a in plain]
    assert info["trip_time"] == "recorded"
    assert info["trip_time_s"] == {"recorded_mean": 48.2, "model_mean": 60.0}  # (171 + 130 + 181) / 10; t_ij 60 s
    cfg = P.policy_config(neighbors="all")
    for r in run_episodes(sc, MaxWeight(sc, cfg), own, 200, 100):  # invariants checked
        assert r.served + r.waiting_at_end == r.arrivals


def test_replay_trip_time_is_a_one_line_error_naming_the_key():
    import config as params
    from common.errors import UserError

    raw = P.raw({"eval.arrivals": "replay"})
    raw["eval"]["replay_trip_time"] = "recorded"
    assert params.validate(raw).eval.replay_trip_time == "recorded"
    with pytest.raises(UserError, match="'eval.replay_trip_time'") as ei:
        params.validate(P.raw({"eval.replay_trip_time": "observed"}))
    assert "\n" not in str(ei.value)
    # on Poisson episodes it would do nothing, so it is refused
    with pytest.raises(UserError, match="eval.replay_trip_time: recorded needs eval.arrivals: replay") as ei:
        params.validate(P.raw({"eval.replay_trip_time": "recorded"}))
    assert "\n" not in str(ei.value)
