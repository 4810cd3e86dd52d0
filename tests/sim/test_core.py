"""The compiled core: hand-computed episodes, conservation, Little's law, the pure-Python reference,
batched == one at a time, determinism, and the y constraint."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.arrivals import episode_seed_sequence, sample_episode
from sim.core import BatchSim, InvalidActionError, InvariantError
from sim.policies.maxweight import MaxWeight
from sim.policies.nopolicy import NoRebalancing
from sim.reference import maxweight_reference, run_reference
from sim.runner import run_episodes
from tests.scenarios import arrivals, line_scenario, paper_like_scenario, random_policy, random_scenario
from tests import params as P

TWO = [[0, 10], [10, 0]]


def _run(sim: BatchSim, decide=None):
    """Step a single-episode sim to the end with decide(sim) -> (n, n) y (default: none)."""
    while not sim.done[0]:
        y = np.zeros((1, sim.n, sim.n), np.int64) if decide is None else decide(sim)[None]
        sim.step(y)
        sim.check_invariants(0)
    return sim.result(0)


def test_hand_computed_episode_without_rebalancing():
    sc = line_scenario(TWO, fleet=1)  # one vehicle, starting at node 0
    sim = BatchSim(sc, 1, horizon_s=50, interval_s=20)
    sim.load(0, arrivals([(0, 0, 1), (0, 0, 1), (5, 1, 0)]))
    assert sim.p.tolist() == [[1, 0]] and sim.v.tolist() == [[0, 0]]  # A left at once, B waits
    sim.check_invariants(0)
    sim.step(np.zeros((1, 2, 2), np.int64))
    # steps 0-4: B waits (1); 5-9: B and C (2); 10-19: B (1) -> area 25 over the 20 steps
    assert sim.st.last_area[0] == 25 and sim.last_queue_mean[0] == pytest.approx(1.25)
    r = _run(sim)
    assert (r.arrivals, r.served, r.waiting_at_end) == (3, 3, 0)
    assert r.served_wait_s == 0 + 5 + 20 and r.total_wait_s == 25
    assert r.occupied_miles == pytest.approx(0.3) and r.rebalance_trips == 0 and r.evmt_miles == 0
    assert r.decisions == 3
    np.testing.assert_array_equal(r.samples_p, [[1, 0], [0, 0], [0, 0]])
    np.testing.assert_array_equal(r.samples_v, [[0, 0], [0, 0], [0, 1]])


def test_hand_computed_rebalancing_trip():
    sc = line_scenario(TWO, fleet=1)
    sim = BatchSim(sc, 1, horizon_s=40, interval_s=20)
    sim.load(0, arrivals([(3, 1, 0)]))
    sim.step(np.array([[[0, 1], [0, 0]]]))  # send the vehicle to node 1: it arrives at t = 10
    assert sim.last_evmt[0] == pytest.approx(0.1) and sim.st.last_trips[0] == 1
    assert sim.st.last_area[0] == 7  # the passenger waits through steps 3..9
    r = _run(sim)
    assert r.served_wait_s == 7 and r.total_wait_s == 7 and r.rebalance_trips == 1
    assert r.evmt_miles == pytest.approx(0.1) and r.avg_evmt_per_trip == pytest.approx(0.1)


def test_passengers_still_waiting_at_the_horizon_count_until_T():
    sc = line_scenario(TWO, fleet=0)
    sim = BatchSim(sc, 1, horizon_s=30, interval_s=10)
    sim.load(0, arrivals([(4, 0, 1), (25, 1, 0)]))
    r = _run(sim)
    assert r.served == 0 and r.waiting_at_end == 2
    assert r.total_wait_s == (30 - 4) + (30 - 25)


@pytest.mark.parametrize("bad", [
    [[0, 2], [0, 0]],   # more than the idle vehicle
    [[1, 0], [0, 0]],   # to itself
    [[0, -1], [0, 0]],  # negative
    [[0, 0], [1, 0]],   # node 1 has no idle vehicle
])
def test_a_decision_breaking_the_constraint_raises(bad):
    sc = line_scenario(TWO, fleet=1)
    sim = BatchSim(sc, 1, horizon_s=40, interval_s=20)
    sim.load(0, arrivals([]))
    before = sim.st.t.copy()
    with pytest.raises(InvalidActionError):
        sim.step(np.array([bad]))
    assert (sim.st.t == before).all() and sim.v.tolist() == [[1, 0]]  # nothing was applied


def test_clip_repairs_in_documented_order():
    sc = line_scenario([[0, 10, 10], [10, 0, 10], [10, 10, 0]], fleet=6)  # 2 idle per node
    sim = BatchSim(sc, 1, horizon_s=40, interval_s=20)
    sim.load(0, arrivals([]))
    sim.step(np.array([[[5, 1, 4], [-3, 0, 1], [0, 0, 0]]]), clip=True)
    # node 0: diagonal ignored, 1 to node 1, the last of its 2 vehicles to node 2; node 1: only 1 to node 2
    np.testing.assert_array_equal(sim.st.y_count[0], [[0, 1, 1], [0, 0, 1], [0, 0, 0]])
    sim.check_invariants(0)


def test_invariant_checks_can_fail():
    sc = random_scenario(2, n=3, fleet=6)
    sim = BatchSim(sc, 1, 500, 50)
    sim.load(0, sample_episode(sc.lam, 500, episode_seed_sequence(0, 0)))
    sim.step(np.zeros((1, 3, 3), np.int64))
    sim.check_invariants(0)
    sim.st.v[0, 0] += 1
    with pytest.raises(InvariantError, match="vehicles not conserved"):
        sim.check_invariants(0)
    sim.st.v[0, 0] -= 1
    sim.st.area[0] += 1
    with pytest.raises(InvariantError, match="Little's law"):
        sim.check_invariants(0)


# ------------------------------------------------------------------ properties
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000), n=st.integers(2, 5), fleet=st.integers(0, 25),
    horizon=st.integers(1, 700), interval=st.integers(1, 120), max_tt=st.integers(1, 90),
    rate=st.floats(0.01, 1.5),
)
def test_conservation_littles_law_and_reference_agree(seed, n, fleet, horizon, interval, max_tt, rate):
    """Random networks and random valid decisions: invariants hold at every decision, and the
    pure-Python reference, fed the same passengers and decisions, gives identical results."""
    sc = random_scenario(seed, n=n, fleet=fleet, max_tt=max_tt, rate=rate)
    arr = sample_episode(sc.lam, horizon, episode_seed_sequence(seed, 0))
    sim = BatchSim(sc, 1, horizon, interval)
    sim.load(0, arr)
    sim.check_invariants(0)
    log = {}
    policy = random_policy(seed)

    def decide(s):
        y = policy(s)
        log[int(s.t[0])] = (s.p[0].tolist(), s.v[0].tolist(), y)
        return y

    r = _run(sim, decide)
    assert r.decisions == -(-horizon // interval) == len(log)
    assert r.arrivals == arr.count == r.served + r.waiting_at_end

    def replay(t, p, v):
        p0, v0, y = log[t]
        assert (p, v) == (p0, v0), f"state differs from the core at t={t}"
        return y.tolist()

    ref = run_reference(sc, arr, replay, horizon, interval)
    for key in ("arrivals", "served", "waiting_at_end", "total_wait_s", "served_wait_s", "rebalance_trips"):
        assert ref[key] == getattr(r, key), key
    assert ref["evmt_miles"] == pytest.approx(r.evmt_miles, abs=1e-9)
    assert ref["occupied_miles"] == pytest.approx(r.occupied_miles, abs=1e-9)
    assert ref["idle_at_end"] + ref["in_transit_at_end"] == fleet


@pytest.mark.parametrize("fleet", [1000, 600])
def test_reference_matches_the_core_on_the_paper_like_scenario_with_maxweight(fleet):
    """Independent implementations of the dynamics and of MaxWeight agree exactly."""
    sc = paper_like_scenario(fleet=fleet)
    pol = MaxWeight(sc, P.policy_config(neighbors=15))
    arr = sample_episode(sc.lam, 7200, episode_seed_sequence(0, 0))
    core = run_episodes(sc, pol, [arr], 7200, 100)[0]
    ref = run_reference(sc, arr, maxweight_reference(pol.nbr), 7200, 100)
    assert core.rebalance_trips > 100  # the policy did something
    for key in ("arrivals", "served", "waiting_at_end", "total_wait_s", "served_wait_s", "rebalance_trips"):
        assert ref[key] == getattr(core, key), key
    assert ref["evmt_miles"] == pytest.approx(core.evmt_miles)


def _fields(r):
    return (r.arrivals, r.served, r.waiting_at_end, r.total_wait_s, r.served_wait_s, r.rebalance_trips,
            r.evmt_miles, r.occupied_miles, r.decisions, r.samples_p.tobytes(), r.samples_v.tobytes())


@pytest.mark.parametrize("policy_cls", [MaxWeight, NoRebalancing])
def test_batched_equals_one_at_a_time_and_is_deterministic(policy_cls):
    sc = random_scenario(4, n=5, fleet=30, max_tt=200, rate=0.5)
    pol = policy_cls(sc, P.policy_config(neighbors=3))
    arr = [sample_episode(sc.lam, 3000, episode_seed_sequence(9, e)) for e in range(6)]
    batch = run_episodes(sc, pol, arr, 3000, 100)
    alone = [run_episodes(sc, pol, [a], 3000, 100)[0] for a in arr]
    again = run_episodes(sc, pol, arr, 3000, 100)
    assert [_fields(r) for r in batch] == [_fields(r) for r in alone] == [_fields(r) for r in again]
    assert len({r.total_wait_s for r in batch}) > 1  # the episodes really differ


def test_a_reloaded_slot_starts_clean():
    sc = random_scenario(6, n=3, fleet=9)
    arr = [sample_episode(sc.lam, 800, episode_seed_sequence(1, e)) for e in range(2)]
    sim = BatchSim(sc, 1, 800, 100)
    sim.load(0, arr[0])
    _run(sim)
    sim.load(0, arr[1])
    second = _run(sim)
    fresh = BatchSim(sc, 1, 800, 100)
    fresh.load(0, arr[1])
    assert _fields(second) == _fields(_run(fresh))


def test_capacity_grows_for_a_large_episode():
    sc = random_scenario(6, n=3, fleet=9)
    sim = BatchSim(sc, 2, 800, 100, capacity=4)
    big = sample_episode(sc.lam, 800, episode_seed_sequence(1, 0))
    assert big.count > 4
    sim.load(0, big)
    sim.load(1, big)
    while not sim.done.all():
        sim.step(np.zeros((2, 3, 3), np.int64))
    assert sim.result(0).arrivals == sim.result(1).arrivals == big.count


def test_vehicles_due_per_interval():
    sc = random_scenario(13, n=4, fleet=40, max_tt=450, rate=0.4)
    sim = BatchSim(sc, 1, 3000, 100)
    sim.load(0, sample_episode(sc.lam, 3000, episode_seed_sequence(3, 0)))
    for _ in range(7):
        sim.step(np.zeros((1, 4, 4), np.int64))
    t, R = int(sim.t[0]), sim.net.mask + 1
    ring = sim.st.due[0].astype(np.int64)
    expected = np.array([sum(ring[(t + s) % R] for s in range(100 * k + 1, 100 * (k + 1) + 1)) for k in range(3)])
    np.testing.assert_array_equal(sim.due(3)[0], expected)
    # everything in transit arrives within t_max <= 5 intervals
    np.testing.assert_array_equal(sim.due(5)[0].sum(axis=0), sim.in_transit[0])
    assert sim.in_transit[0].sum() > 0


def test_moves_are_checked_like_a_dense_decision():
    """The compiled policies hand the core (origin, destination, count) moves instead of y."""
    from sim.core import moves_and_advance

    sc = line_scenario([[0, 10, 10], [10, 0, 10], [10, 10, 0]], fleet=6)  # 2 idle per node
    asked = np.zeros(3, np.int64)
    for bad in ([[0, 1, 3]], [[0, 0, 1]], [[1, 2, -1]], [[0, 1, 1], [0, 2, 2]]):
        sim = BatchSim(sc, 1, horizon_s=40, interval_s=20)
        sim.load(0, arrivals([]))
        code = moves_and_advance(sim.st, sim.net, 0, np.array(bad, np.int64), len(bad), False, asked)
        assert code == bad[0][0] + 1 and sim.t[0] == 0 and sim.v.tolist() == [[2, 2, 2]]
    sim = BatchSim(sc, 1, horizon_s=40, interval_s=20)
    sim.load(0, arrivals([]))
    dense = BatchSim(sc, 1, horizon_s=40, interval_s=20)
    dense.load(0, arrivals([]))
    ok = np.array([[0, 1, 1], [2, 1, 2], [0, 1, 1]], np.int64)  # repeated pairs add up
    assert moves_and_advance(sim.st, sim.net, 0, ok, 3, False, asked) == 0
    dense.step(np.array([[[0, 2, 0], [0, 0, 0], [0, 2, 0]]]))
    np.testing.assert_array_equal(sim.st.y_count, dense.st.y_count)
    np.testing.assert_array_equal(sim.st.due, dense.st.due)
    assert sim.t[0] == dense.t[0] == 20
