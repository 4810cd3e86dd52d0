"""Benchmark policies: known answers on hand-computed states, the y constraint, and both run paths."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.errors import UserError
from sim.arrivals import episode_seed_sequence, sample_episode
from sim.policies import Decision
from sim.policies.registry import BENCHMARKS, make_policy
from sim.policies.backpressure import BackPressure
from sim.policies.costsensitive import CostSensitive
from sim.policies.maxweight import MaxWeight
from sim.policies.nopolicy import NoRebalancing
from sim.policies.proportional import Proportional
from sim.policies.costsensitive import desired_vehicles
from sim.policies.fluidlp import FluidLP, target_shares
from sim.runner import run_episodes
from tests.scenarios import draw_post_matching, line_scenario, random_scenario
from tests import params as P


def line(hop: int, n: int = 4, fleet: int = 0):
    """Nodes 0..n-1 on a line, t_ij = hop * |i - j| seconds, d_ij = t_ij / 100 miles."""
    return line_scenario([[hop * abs(i - j) for j in range(n)] for i in range(n)], fleet=fleet)


def decision(p, v, due=None, fleet=0):
    p, v = np.array(p, np.int64), np.array(v, np.int64)
    due = np.zeros((3, len(p)), np.int64) if due is None else np.array(due, np.int64)
    return Decision(t=0, p=p, v=v, in_transit=due.sum(axis=0), due=due, fleet=fleet)


def nonzero(y):
    return {(int(i), int(j)): int(y[i, j]) for i, j in zip(*np.nonzero(y))}


K2 = P.policy_config(neighbors=2)


def random_batch(rng, episodes: int, n: int, fleet: int):
    """A DecisionBatch of ``episodes`` random states: up to 5 idle per station, passengers waiting only where
    none are idle, up to 2 vehicles due per interval over 3 intervals."""
    from sim.policies import DecisionBatch

    v = rng.integers(0, 6, (episodes, n))
    p = np.where(v == 0, rng.integers(0, 4, (episodes, n)), 0)
    due = rng.integers(0, 3, (episodes, 3, n))
    return DecisionBatch(t=np.zeros(episodes), p=p, v=v, in_transit=due.sum(axis=1), due=due, fleet=fleet)


def test_line_neighbourhoods_used_below():
    np.testing.assert_array_equal(line(10).neighbors(2), [[1, 2], [0, 2], [1, 3], [2, 1]])


# --------------------------------------------------------------------- MaxWeight
def test_maxweight_known_answer():
    # node 0 needs 3, node 3 needs 1; spares: node 1 has 2, node 2 has 1.
    y = MaxWeight(line(10), K2).decide(decision([3, 0, 0, 1], [0, 2, 1, 0]))
    # longest queue first, each vehicle from the neighbour with the most spare (ties: nearer):
    # 1->0, 1->0 (tie 1 vs 2 broken by distance), then 2->0; node 3's neighbours are empty.
    assert nonzero(y) == {(1, 0): 2, (2, 0): 1}


def test_maxweight_serves_the_longest_queue_first_and_stops_at_the_need():
    y = MaxWeight(line(10), K2).decide(decision([1, 0, 2, 0], [0, 5, 0, 0]))
    assert nonzero(y) == {(1, 2): 2, (1, 0): 1}  # node 1 neighbours both; 2 left idle
    assert MaxWeight(line(10), K2).decide(decision([0, 0, 0, 0], [1, 2, 3, 4])).sum() == 0


# ------------------------------------------------------------------ BackPressure
def test_backpressure_known_answer_declines_long_trips():
    sc = line(100)  # one mile per hop
    y = BackPressure(sc, P.policy_config(neighbors=2, backpressure_scale_miles=1.0, backpressure_pull="waiting", backpressure_f="log")).decide(
        decision([3, 0, 0, 1], [0, 2, 1, 0]))
    # 1->0: ln(1+2) - 1 = 0.10 > 0, then ln(1+1) - 1 < 0 and 2->0: ln 2 - 2 < 0; node 3: all scores < 0
    assert nonzero(y) == {(1, 0): 1}
    # MaxWeight ignores the distance on the same state
    assert nonzero(MaxWeight(sc, K2).decide(decision([3, 0, 0, 1], [0, 2, 1, 0]))) == {(1, 0): 2, (2, 0): 1}


def test_backpressure_prefers_the_nearer_of_similar_supplies():
    sc = line(100)
    pol = BackPressure(sc, P.policy_config(neighbors=2, backpressure_scale_miles=1.0, backpressure_pull="waiting", backpressure_f="log"))
    # node 0 needs 1. Node 1 (1 mi, 5 spare) scores ln 6 - 1 = 0.79; node 2 (2 mi, 20 spare) scores
    # ln 21 - 2 = 1.04, so the much bigger supply wins despite the distance; with 9 spare it does not.
    assert nonzero(pol.decide(decision([1, 0, 0, 0], [0, 5, 20, 0]))) == {(2, 0): 1}
    assert nonzero(pol.decide(decision([1, 0, 0, 0], [0, 5, 9, 0]))) == {(1, 0): 1}  # ln 10 - 2 = 0.30


# ------------------------------------------------------------------ Proportional
def test_proportional_known_answer():
    y = Proportional(line(10), K2).decide(decision([3, 0, 0, 1], [0, 2, 1, 0]))
    # node 1 (neighbours 0, 2; queues 3, 0) sends both to 0; node 2 (neighbours 1, 3) sends its one to 3
    assert nonzero(y) == {(1, 0): 2, (2, 3): 1}


def test_proportional_largest_remainder():
    sc = line_scenario([[0, 1, 2, 3], [1, 0, 9, 9], [2, 9, 0, 9], [3, 9, 9, 0]], fleet=0)
    pol = Proportional(sc, P.policy_config(neighbors=3))
    # quotas 5/3 each: floors 1, 1, 1 and the 2 left go to the nearer neighbours (equal remainders)
    assert pol.decide(decision([0, 1, 1, 1], [5, 0, 0, 0]))[0].tolist() == [0, 2, 2, 1]
    # quotas 5/7, 10/7, 20/7: floors 0, 1, 2; remainders 5/7, 3/7, 6/7 -> nodes 3 and 1 get one more
    assert pol.decide(decision([0, 1, 2, 4], [5, 0, 0, 0]))[0].tolist() == [0, 1, 1, 3]
    assert pol.decide(decision([0, 0, 0, 0], [5, 0, 0, 0])).sum() == 0  # no queue, no dispatch


# ----------------------------------------------------------------- CostSensitive
TRI = [[0, 10, 30], [10, 0, 15], [30, 15, 0]]


def test_desired_vehicles_formula():
    assert desired_vehicles(np.array([6, 3, 1]), np.array([0, 0, 4])) == (10 - 3) // 3
    assert desired_vehicles(np.array([0, 0, 0]), np.array([5, 0, 0])) == -2  # floor of a negative share


def test_costsensitive_uses_a_cheaper_relay_when_it_exists():
    pol = CostSensitive(line_scenario(TRI, fleet=9), P.policy_config())
    # available 6, 3, 0 -> v^d = 3; node 2 is short by 3. Sending 0->2 costs 90, relaying 0->1->2 costs 75.
    y = pol.decide(decision([0, 0, 0], [6, 3, 0]))
    assert nonzero(y) == {(0, 1): 3, (1, 2): 3}
    assert pol.diagnostics()["solved"] == 1 and pol.diagnostics()["shortfall"] == 0


def test_costsensitive_counts_vehicles_due_soon_and_unmet_passengers():
    pol = CostSensitive(line_scenario(TRI, fleet=10), P.policy_config())
    # available = idle + due in the next interval = 6, 3, 1; unmet = 4 - 1 = 3; v^d = floor(7 / 3) = 2
    d = decision([0, 0, 4], [6, 3, 0], due=[[0, 0, 1], [0, 0, 0], [0, 0, 0]])
    assert nonzero(pol.decide(d)) == {(1, 2): 1}
    # vehicles due later than the look-ahead do not count: now node 2 has 0 available and v^d = 1
    late = decision([0, 0, 4], [6, 3, 0], due=[[0, 0, 0], [0, 0, 1], [0, 0, 0]])
    assert nonzero(pol.decide(late)) == {(1, 2): 1}
    assert pol.counts["decisions"] == 2


def test_costsensitive_shortfall_and_trivial_decisions():
    pol = CostSensitive(line_scenario(TRI, fleet=6), P.policy_config())
    # available 3, 3, 0 -> v^d = 2: node 2 needs 2 but only node 0 has idle vehicles to spare (one)
    y = pol.decide(decision([0, 0, 0], [3, 0, 0], due=[[0, 3, 0], [0, 0, 0], [0, 0, 0]]))
    assert nonzero(y) == {(0, 2): 1}
    assert pol.counts["shortfall"] == 1
    assert pol.decide(decision([0, 0, 0], [2, 2, 2])).sum() == 0
    assert pol.counts["trivial"] == 1


def _brute_force(tt, idle, avail, vd):
    """Cheapest y meeting v^d (None if infeasible), by enumeration."""
    n = len(idle)
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    best = None
    for ys in itertools.product(*[range(idle[i] + 1) for i, _ in pairs]):
        y = np.zeros((n, n), int)
        for (i, j), a in zip(pairs, ys):
            y[i, j] = a
        if (y.sum(axis=1) > idle).any() or (avail + y.sum(axis=0) - y.sum(axis=1) < vd).any():
            continue
        cost = int((tt * y).sum())
        best = cost if best is None else min(best, cost)
    return best


def test_costsensitive_is_optimal_against_brute_force():
    rng = np.random.default_rng(0)
    checked = 0
    for case in range(40):
        sc = random_scenario(case, n=3, fleet=0, max_tt=50)
        pol = CostSensitive(sc, P.policy_config())
        idle = rng.integers(0, 3, 3)
        due0 = rng.integers(0, 3, 3)
        p = np.where(idle == 0, rng.integers(0, 2, 3), 0)
        d = decision(p, idle, due=[due0, [0, 0, 0], [0, 0, 0]])
        avail = idle + due0
        vd = desired_vehicles(avail, p)
        y = pol.decide(d)
        assert (y >= 0).all() and (y.sum(axis=1) <= idle).all() and (np.diag(y) == 0).all()
        best = _brute_force(sc.tt, idle, avail, vd)
        if best is not None:
            assert (avail + y.sum(axis=0) - y.sum(axis=1) >= vd).all()
            assert int((sc.tt * y).sum()) == best
            checked += 1
    assert checked > 10 and pol.counts["integral_resolves"] == 0


SPARSE = P.policy_config(costsensitive_pairs="surplus_to_short")


def test_the_sparser_program_skips_relays_through_stations_at_their_target():
    # TRI breaks the triangle inequality (30 > 10 + 15): the full program relays 0 -> 1 -> 2 through
    # node 1, which sits at v^d; the sparser one may only send from surplus (node 0) to short (node 2).
    pol = CostSensitive(line_scenario(TRI, fleet=9), SPARSE)
    assert nonzero(pol.decide(decision([0, 0, 0], [6, 3, 0]))) == {(0, 2): 3}


@settings(max_examples=60, deadline=None)
@given(st.integers(3, 9), st.integers(0, 10_000))
def test_the_sparser_program_costs_the_same_where_travel_times_are_a_metric(n, seed):
    rng = np.random.default_rng(seed)
    xy = rng.integers(0, 40, size=(n, 2))
    tt = np.abs(xy[:, None, :] - xy[None, :, :]).sum(axis=2) + 1  # city-block distances: a metric, plus 1 s
    np.fill_diagonal(tt, 0)
    sc = line_scenario(tt.tolist(), fleet=0)
    idle = rng.integers(0, 6, n)
    due = np.zeros((3, n), np.int64)
    due[0] = rng.integers(0, 3, n)
    p = np.where(idle == 0, rng.integers(0, 3, n), 0)
    d = decision(p, idle, due=due)
    full, sparse = CostSensitive(sc, P.policy_config()).decide(d), CostSensitive(sc, SPARSE).decide(d)
    avail = idle + due[0]
    balance = lambda y: avail + y.sum(axis=0) - y.sum(axis=1)  # noqa: E731
    assert (sparse.sum(axis=1) <= idle).all() and (sparse >= 0).all()
    assert int((tt * sparse).sum()) == int((tt * full).sum())  # the same cost, the optimum's
    vd = desired_vehicles(avail, p)
    assert (np.minimum(balance(sparse), vd) == np.minimum(balance(full), vd)).all() or (
        np.maximum(vd - balance(sparse), 0).sum() == np.maximum(vd - balance(full), 0).sum())


# ----------------------------------------------------------------------- FluidLP
def two_zone(lam01: float, lam10: float, fleet: int = 0):
    """Two zones 100 s apart with the given rates 0 -> 1 and 1 -> 0."""
    sc = line_scenario([[0, 100], [100, 0]], fleet=fleet)
    lam = np.array([[0.0, lam01], [lam10, 0.0]])
    return dataclasses.replace(sc, lam=lam)


def test_fluidlp_target_shares_by_hand():
    lam = np.array([[0.0, 0.3], [0.1, 0.0]])  # zone 0 sends 0.3/s, zone 1 0.1/s
    np.testing.assert_allclose(target_shares(lam, np.ones((2, 2)), "arrivals"), [0.75, 0.25])
    np.testing.assert_allclose(target_shares(lam, np.ones((2, 2)), "even"), [0.5, 0.5])
    # the fluid optimum sends 0.2/s empty from 1 to 0 (1 gains 0.3, loses 0.1): departures 0.3 and 0.3
    np.testing.assert_allclose(target_shares(lam, np.ones((2, 2)), "fluid"), [0.5, 0.5])


def test_fluidlp_two_zones_by_hand():
    pol = FluidLP(two_zone(0.3, 0.1), P.policy_config())
    # supply 0 + 0 - 0 = 0 at zone 0 and 8 at zone 1; E = 8 -> targets floor(0.75 * 8) = 6, floor(0.25 * 8) = 2
    assert nonzero(pol.decide(decision([0, 0], [0, 8]))) == {(1, 0): 6}
    # zone 0's two waiting passengers count against it: supply -2 and 8, E = 6 -> targets 4 and 1
    assert nonzero(pol.decide(decision([2, 0], [0, 8]))) == {(1, 0): 6}
    # a vehicle due at zone 0 within the next interval counts as its supply: -1 and 8, E = 7 -> 5 and 1
    d = decision([2, 0], [0, 8], due=[[1, 0], [0, 0], [0, 0]])
    assert nonzero(pol.decide(d)) == {(1, 0): 6}
    # ... one due later does not: supply -2 and 8 again
    late = decision([2, 0], [0, 8], due=[[0, 0], [1, 0], [0, 0]])
    assert nonzero(pol.decide(late)) == {(1, 0): 6}
    # at its targets already: nothing to solve
    assert pol.decide(decision([0, 0], [6, 2])).sum() == 0 and pol.counts["trivial"] == 1


def test_fluidlp_three_zones_by_hand():
    # zones 0 - 1 - 2 on a line (10 s hops, 0 -> 2 20 s), demand only out of zone 2 (to 0 and 1, equally)
    sc = line(10, n=3)
    lam = np.zeros((3, 3))
    lam[2, 0] = lam[2, 1] = 0.05
    pol = FluidLP(dataclasses.replace(sc, lam=lam), P.policy_config())
    # supplies 4, 2, 0 with nobody waiting: E = 6, every vehicle's target is zone 2 (share 1):
    # the cheapest plan sends zone 1's two (20 s) and zone 0's four (80 s)
    assert nonzero(pol.decide(decision([0, 0, 0], [4, 2, 0]))) == {(0, 2): 4, (1, 2): 2}
    # more waiting than vehicles (E = 6 - 9 < 0): targets 0; the idle go to the queue nearest first
    # (zone 2 is short by 9 and only six can come)
    y = pol.decide(decision([0, 0, 9], [4, 2, 0]))
    assert nonzero(y) == {(0, 2): 4, (1, 2): 2} and pol.counts["shortfall"] == 1


def test_fluidlp_uses_each_time_bins_shares():
    sc = two_zone(0.3, 0.1)
    binned = dataclasses.replace(sc, bins=((0, 100), (100, 200)),
                                 bin_lam=np.stack([sc.lam, sc.lam[::-1, ::-1]]))
    pol = FluidLP(binned, P.policy_config())
    early = decision([0, 0], [0, 8])
    late = Decision(t=150, p=early.p, v=early.v, in_transit=early.in_transit, due=early.due, fleet=0)
    assert nonzero(pol.decide(early)) == {(1, 0): 6}
    assert nonzero(pol.decide(late)) == {(1, 0): 2}  # the second bin's shares are 0.25 and 0.75


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_fluidlp_is_optimal_against_brute_force_where_travel_times_are_a_metric(seed):
    rng = np.random.default_rng(seed)
    xy = rng.integers(0, 40, size=(3, 2))
    tt = np.abs(xy[:, None, :] - xy[None, :, :]).sum(axis=2) + 1
    np.fill_diagonal(tt, 0)
    sc = line_scenario(tt.tolist(), fleet=0)
    pol = FluidLP(dataclasses.replace(sc, lam=rng.uniform(0, 1, (3, 3)) * (1 - np.eye(3))), P.policy_config())
    idle = rng.integers(0, 4, 3)
    due = np.zeros((3, 3), np.int64)
    due[0] = rng.integers(0, 3, 3)
    p = np.where(idle == 0, rng.integers(0, 4, 3), 0)
    d = decision(p, idle, due=due)
    supply, target = pol.targets(d)
    np.testing.assert_array_equal(supply, idle + due[0] - p)
    assert target.sum() <= max(supply.sum(), 0) and (target >= 0).all()
    y = pol.decide(d)
    assert (y >= 0).all() and (y.sum(axis=1) <= idle).all() and (np.diag(y) == 0).all()
    best = _brute_force(tt, idle, supply, target)
    if best is not None:  # feasible: the plan meets every target at the least cost
        assert (supply + y.sum(axis=0) - y.sum(axis=1) >= target).all()
        assert int((tt * y).sum()) == best


# ---------------------------------------------------------------------- all
@st.composite
def states(draw):
    n = draw(st.integers(2, 6))
    seed = draw(st.integers(0, 1000))
    v, p = draw_post_matching(draw, st, n, v_max=12, p_max=12)
    due = np.array(draw(st.lists(st.integers(0, 5), min_size=3 * n, max_size=3 * n)), np.int64).reshape(3, n)
    k = draw(st.integers(1, n - 1))
    return random_scenario(seed, n=n), decision(p, v, due=due), k


@settings(max_examples=60, deadline=None)
@given(states())
def test_no_policy_ever_breaks_the_constraint(state):
    sc, d, k = state
    for name in BENCHMARKS:
        y = make_policy(name, sc, P.policy_config(neighbors=k)).decide(d)
        assert y.shape == (sc.n, sc.n) and y.dtype == np.int64, name
        assert (y >= 0).all() and (np.diag(y) == 0).all(), name
        assert (y.sum(axis=1) <= d.v).all(), name
        if make_policy(name, sc, P.policy_config(neighbors=k)).uses_neighbors:  # only within Neighbor(i)
            nbr = sc.neighbors(k)
            for i, j in zip(*np.nonzero(y)):
                assert j in nbr[i] or i in nbr[j], name


def test_unknown_policy_is_a_clear_error():
    with pytest.raises(UserError, match="unknown policy 'Foo'"):
        make_policy("Foo", line(10), P.policy_config())


@pytest.mark.parametrize("cls", [MaxWeight, BackPressure, Proportional, NoRebalancing])
def test_compiled_and_python_paths_agree(cls):
    sc = random_scenario(8, n=6, fleet=40, max_tt=300, rate=0.6)
    pol = cls(sc, P.policy_config(neighbors=3, backpressure_scale_miles=0.5))
    arr = [sample_episode(sc.lam, 4000, episode_seed_sequence(2, e)) for e in range(3)]
    fast = run_episodes(sc, pol, arr, 4000, 100, compiled=True)
    slow = run_episodes(sc, pol, arr, 4000, 100, compiled=False)
    for a, b in zip(fast, slow):
        assert a.scalars() == b.scalars()
        np.testing.assert_array_equal(a.samples_p, b.samples_p)
    if cls is not NoRebalancing:
        assert sum(r.rebalance_trips for r in fast) > 0


def test_every_policy_sees_the_same_passengers():
    sc = random_scenario(9, n=5, fleet=25, max_tt=200, rate=0.5)
    arr = [sample_episode(sc.lam, 3000, episode_seed_sequence(4, e)) for e in range(2)]
    arrivals = {name: [r.arrivals for r in run_episodes(sc, make_policy(name, sc, K2), arr, 3000, 100)]
                for name in BENCHMARKS}
    assert len({tuple(a) for a in arrivals.values()}) == 1
    assert arrivals["None"] == [a.count for a in arr]


def test_costsensitive_batched_program_equals_one_at_a_time():
    """Blocks of one LP give each episode its own optimum, ties included (symmetric line network)."""
    sc = line(10, n=5, fleet=40)
    pol = CostSensitive(sc, P.policy_config())
    rng = np.random.default_rng(3)
    for _ in range(10):
        db = random_batch(rng, 4, 5, 40)
        together = pol.decide_batch(db)
        alone = np.stack([pol.decide(db.episode(b)) for b in range(4)])
        np.testing.assert_array_equal(together, alone)
    assert pol.counts["solved"] > 10


def test_costsensitive_episodes_batched_equal_one_at_a_time():
    sc = random_scenario(12, n=5, fleet=30, max_tt=200, rate=0.4)
    pol = CostSensitive(sc, P.policy_config())
    arr = [sample_episode(sc.lam, 2000, episode_seed_sequence(5, e)) for e in range(3)]
    batch = run_episodes(sc, pol, arr, 2000, 100)
    alone = [run_episodes(sc, pol, [a], 2000, 100)[0] for a in arr]
    assert [r.scalars() for r in batch] == [r.scalars() for r in alone]
    assert sum(r.rebalance_trips for r in batch) > 0


@pytest.mark.parametrize("cls", [CostSensitive, FluidLP])
def test_lp_policies_answer_alike_after_pickling_and_without_their_history(cls):
    """A policy keeps one HiGHS object for its decisions: it must not carry one decision into the next,
    and a pickled policy (as Ray ships it) must make its own and answer the same."""
    import pickle

    sc = random_scenario(21, n=6, fleet=40, max_tt=200, rate=0.4)
    pol = cls(sc, P.policy_config())
    rng = np.random.default_rng(8)
    batches = [random_batch(rng, 3, 6, 40) for _ in range(6)]
    answers = [pol.decide_batch(db) for db in batches]
    copy = pickle.loads(pickle.dumps(pol))
    for db, y in zip(batches[::-1], answers[::-1]):
        np.testing.assert_array_equal(copy.decide_batch(db), y)
        np.testing.assert_array_equal(cls(sc, P.policy_config()).decide_batch(db), y)
    assert pol.counts["solved"] > 5 and pol.counts["failed"] == 0


def test_costsensitives_time_limit_holds_for_each_decision_not_for_all_of_them():
    """HiGHS measures its time limit against the solver's run time over all its runs: a policy that
    reuses one solver must give each decision the whole limit. 0.01 s is a hundred times one of these
    solves and far less than the hundreds of solves below take together."""
    sc = random_scenario(21, n=6, fleet=40, max_tt=200, rate=0.4)
    pol = CostSensitive(sc, P.policy_config(costsensitive_time_limit_s=0.01))
    rng = np.random.default_rng(9)
    for _ in range(600):
        pol.decide_batch(random_batch(rng, 1, 6, 40))
    assert pol._highs.getRunTime() > 0.02  # the solves together ran past the limit
    assert pol.counts["solved"] > 400 and pol.counts["failed"] == 0 and pol.counts["time_limit"] == 0
