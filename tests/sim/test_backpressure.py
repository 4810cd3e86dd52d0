"""Mirror BackPressure's readings: hand-computed decisions, feasibility, termination, both paths, default."""

from __future__ import annotations

import dataclasses

import csv
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import config
from common.errors import UserError
from common.io import read_matrix_csv
from common.paths import PAPER_DIR
from sim.arrivals import episode_seed_sequence, paper_episode, sample_episode
from sim.policies import Decision
from sim.policies.backpressure import PULLS, SHAPES, BackPressure
from sim.readings import READINGS, label
from sim.runner import run_episodes
from sim.scenario import Scenario
from tests import params as P
from tests.scenarios import draw_post_matching, line_scenario, random_scenario

VARIANTS = [(pull, f) for pull in PULLS for f in SHAPES]


def line(hop: int, n: int = 4, fleet: int = 0):
    """Nodes 0..n-1 on a line, t_ij = hop * |i - j| seconds, d_ij = t_ij / 100 miles."""
    return line_scenario([[hop * abs(i - j) for j in range(n)] for i in range(n)], fleet=fleet)


def decision(p, v):
    p, v = np.array(p, np.int64), np.array(v, np.int64)
    due = np.zeros((3, len(p)), np.int64)
    return Decision(t=0, p=p, v=v, in_transit=due.sum(axis=0), due=due, fleet=int(v.sum()))


def config_(pull, f, beta, k="all"):
    return P.policy_config(neighbors=k, backpressure_pull=pull, backpressure_f=f, backpressure_scale_miles=beta)


def decide(sc, pull, f, beta, p, v, k="all"):
    return BackPressure(sc, config_(pull, f, beta, k)).decide(decision(p, v))


def nonzero(y):
    return {(int(i), int(j)): int(y[i, j]) for i, j in zip(*np.nonzero(y))}


def f_of(shape, beta, v):
    return {"log": beta * math.log1p(v), "linear": beta * v, "sqrt": beta * math.sqrt(v)}[shape]


# ------------------------------------------------------------ known answers
def test_waiting_log_is_the_previous_rule():
    # the two known answers of the original reading (tests/test_sim_policies.py), now named explicitly
    sc = line(100)  # one mile per hop
    assert nonzero(decide(sc, "waiting", "log", 1.0, [3, 0, 0, 1], [0, 2, 1, 0], k=2)) == {(1, 0): 1}
    assert nonzero(decide(sc, "waiting", "log", 1.0, [1, 0, 0, 0], [0, 5, 20, 0], k=2)) == {(2, 0): 1}
    assert nonzero(decide(sc, "waiting", "log", 1.0, [1, 0, 0, 0], [0, 5, 9, 0], k=2)) == {(1, 0): 1}


def test_waiting_linear_and_sqrt_known_answers():
    sc = line(100)
    # node 0 needs 3; node 1 (1 mi) has 2, node 2 (2 mi) has 3. linear, beta = 1: 1->0 scores 2 - 1 = 1,
    # 2->0 scores 3 - 2 = 1 (tie: the nearer, 1); then 1 (1 left): 0, 2: 3 - 2 = 1 -> 2->0;
    # then 2 (2 left): 0.
    assert nonzero(decide(sc, "waiting", "linear", 1.0, [3, 0, 0, 0], [0, 2, 3, 0])) == {(1, 0): 1, (2, 0): 1}
    # sqrt, beta = 1: 1->0 sqrt 2 - 1 = 0.41, 2->0 sqrt 3 - 2 < 0 -> 1->0; then sqrt 1 - 1 = 0:
    # node 0 is given up
    assert nonzero(decide(sc, "waiting", "sqrt", 1.0, [3, 0, 0, 0], [0, 2, 3, 0])) == {(1, 0): 1}
    # nodes without waiting passengers never pull under `waiting`, however unbalanced
    assert decide(sc, "waiting", "linear", 1.0, [0, 0, 0, 0], [9, 0, 0, 0]).sum() == 0


def test_all_linear_spreads_a_pile_until_differences_no_longer_pay():
    sc = line(100)  # one mile per hop, beta = 1 mile per vehicle: score = L_j - (L_i + 1) - d_ji
    # levels 5,0,0,0: 0->1 = 3 (0->2 = 2, 0->3 = 1); 4,1,0,0: 0->1 = 1 = 0->2 (tie: lower i, node 1);
    # 3,2,0,0: 0->1 = -1, 0->2 = 0, 0->3 = -1: nothing positive.
    assert nonzero(decide(sc, "all", "linear", 1.0, [0, 0, 0, 0], [5, 0, 0, 0])) == {(0, 1): 2}


def test_all_before_linear_compares_the_levels_before_the_move():
    sc = line(100)  # score = L_j - L_i - d_ji
    # 5,0,0,0: 0->1 = 4; 4,1,0,0: 0->1 = 2 = 0->2 (node 1); 3,2,0,0: 0->2 = 1; 2,2,1,0: none.
    y = decide(sc, "all_before", "linear", 1.0, [0, 0, 0, 0], [5, 0, 0, 0])
    assert nonzero(y) == {(0, 1): 2, (0, 2): 1}


def test_all_sqrt_known_answer():
    sc = line(100)  # score = sqrt(L_j) - sqrt(L_i + 1) - d_ji
    # 0,9,0,0: 1->0 = 1->2 = 3 - 1 - 1 = 1 (node 0), 1->3 = 0; 1,8,0,0: 1->2 = 0.83 > 1->0 = 0.41;
    # 1,7,1,0: 1->0 = 1->2 = 0.23 (node 0); 2,6,1,0: 1->2 = 0.035 (1->0 < 0); 2,5,2,0: none.
    # Node 3 (2 mi) gets none.
    assert nonzero(decide(sc, "all", "sqrt", 1.0, [0, 0, 0, 0], [0, 9, 0, 0])) == {(1, 0): 2, (1, 2): 2}


def test_all_log_serves_the_queue_first_then_spreads():
    sc = line(50)  # half a mile per hop; node 3 waits for 1 passenger, node 1 has 6
    # 1->3: ln 7 - 0 - 1.0 = 0.95 (the paper's score: a needy node's level stays 0)
    #   > 1->0 = 1->2 = ln 7 - ln 2 - .5;
    # then 1 (5): 1->0 = 1->2 = ln 6 - ln 2 - .5 = 0.60 (node 0) > 1->3 = ln 6 - ln 2 - 1 (node 3 is covered);
    # 1 (4): 1->2 = ln 5 - ln 2 - .5 = 0.42 > 1->0 = ln 5 - ln 3 - .5 = 0.01; 1 (3): every score < 0.
    y = decide(sc, "all", "log", 1.0, [0, 0, 0, 1], [0, 6, 0, 0])
    assert nonzero(y) == {(1, 3): 1, (1, 0): 1, (1, 2): 1}
    # `waiting` on the same state only covers the queue
    assert nonzero(decide(sc, "waiting", "log", 1.0, [0, 0, 0, 1], [0, 6, 0, 0])) == {(1, 3): 1}


def test_all_before_log_known_answer():
    sc = line(50)  # score = ln(1 + L_j) - ln(1 + L_i) - d_ji, 0 for a node still waiting
    # 0,6,0,0 (node 3 waits for 1): 1->0 = 1->2 = ln 7 - .5 = 1.45 (node 0) > 1->3 = ln 7 - 1;
    # 1,5,0,0: 1->2 = ln 6 - .5 = 1.29; 1,4,1,0: 1->3 = ln 5 - 1 = 0.61 > 1->0 = 1->2 = 0.42 (queue covered);
    # 1,3,1,0: 1->3 = ln 4 - ln 1 - 1 = 0.39 > 1->0 = 0.19; 1,2,1,1: every score < 0.
    assert nonzero(decide(sc, "all_before", "log", 1.0, [0, 0, 0, 1], [0, 6, 0, 0])) == {
        (1, 0): 1, (1, 2): 1, (1, 3): 2}


def test_one_vehicle_of_difference_moves_only_under_all_before():
    sc = line(10)  # 0.1 mi per hop
    # all: 1 - (0 + 1) - 0.1 < 0, nothing; all_before: 1 - 0 - 0.1 > 0, the vehicle moves
    # (and the imbalance just moves with it)
    assert decide(sc, "all", "linear", 1.0, [0, 0, 0, 0], [1, 0, 0, 0]).sum() == 0
    assert nonzero(decide(sc, "all_before", "linear", 1.0, [0, 0, 0, 0], [1, 0, 0, 0])) == {(0, 1): 1}


def test_all_before_can_send_a_vehicle_straight_back_and_all_cannot():
    sc = line(10, n=2)
    # levels 2,1: 0->1 = 2 - 1 - 0.1; then 1,2 and node 1 sends its own idle one back: 2 - 1 - 0.1;
    # then 2,1 and node 0 sends its last: 1,2, nobody has an own idle vehicle left.
    # Under `all` 2 - (1 + 1) - 0.1 < 0.
    assert nonzero(decide(sc, "all_before", "linear", 1.0, [0, 0], [2, 1])) == {(0, 1): 2, (1, 0): 1}
    assert decide(sc, "all", "linear", 1.0, [0, 0], [2, 1]).sum() == 0


@pytest.mark.parametrize("pull, f", VARIANTS)
def test_nothing_moves_when_balanced_or_too_far(pull, f):
    sc = line(100)
    assert decide(sc, pull, f, 1.0, [0, 0, 0, 0], [2, 2, 2, 2]).sum() == 0
    assert decide(sc, pull, f, 1.0, [0, 0, 0, 0], [0, 0, 0, 0]).sum() == 0
    # a queue 3 miles from a lone vehicle: f(1) <= 1 mile < 3 under every shape with beta = 1
    assert decide(sc, pull, f, 1.0, [4, 0, 0, 0], [0, 0, 0, 1]).sum() == 0


def test_every_reading_serves_a_near_queue():
    sc = line(10)
    for pull, f in VARIANTS:
        assert nonzero(decide(sc, pull, f, 1.0, [1, 0, 0, 0], [0, 3, 0, 0], k=1))[(1, 0)] >= 1, (pull, f)


# ----------------------------------------------------------- properties
def reference(sc, cfg, p, v):
    """A plain-Python statement of each reading (slow, obvious), to hold the kernel to."""
    nbr = sc.neighbors(cfg.sim.neighbors)
    n, k = nbr.shape
    beta, shape, pull = cfg.sim.backpressure_scale_miles, cfg.sim.backpressure_f, cfg.sim.backpressure_pull
    need, spare = list(map(int, p)), list(map(int, v))
    y = np.zeros((n, n), np.int64)
    f = lambda x: f_of(shape, beta, x)  # noqa: E731
    if pull == "waiting":
        while any(need):
            i = int(np.argmax(need))
            best, j = 0.0, -1
            for c in range(k):
                cand = nbr[i, c]
                if spare[cand] > 0 and f(spare[cand]) - sc.dist[cand, i] > best:
                    best, j = f(spare[cand]) - sc.dist[cand, i], cand
            if j < 0:
                need[i] = 0
                continue
            y[j, i] += 1
            spare[j] -= 1
            need[i] -= 1
        return y
    after = 1 if pull == "all" else 0
    level = list(spare)
    while True:
        best, bi, bj = 0.0, -1, -1
        for i in range(n):
            to = 0.0 if need[i] > 0 else f(level[i] + after)
            for c in range(k):
                j = nbr[i, c]
                if spare[j] > 0 and f(level[j]) - to - sc.dist[j, i] > best:
                    best, bi, bj = f(level[j]) - to - sc.dist[j, i], i, j
        if bi < 0:
            return y
        y[bj, bi] += 1
        spare[bj] -= 1
        level[bj] -= 1
        if need[bi] > 0:
            need[bi] -= 1
        else:
            level[bi] += 1


@st.composite
def states(draw):
    n = draw(st.integers(2, 6))
    seed = draw(st.integers(0, 1000))
    v, p = draw_post_matching(draw, st, n, v_max=15, p_max=8)
    k = draw(st.integers(1, n - 1))
    beta = draw(st.sampled_from([0.05, 0.25, 0.5, 1.0, 2.0, 5.0]))
    pull, f = draw(st.sampled_from(VARIANTS))
    return random_scenario(seed, n=n), p, v, config_(pull, f, beta, k)


def potential(shape, beta, s):
    """Phi = sum_i H(s_i), H(s) = f(1) + ... + f(s) (0 for s <= 0)."""
    return sum(sum(f_of(shape, beta, u) for u in range(1, int(x) + 1)) for x in s)


@settings(max_examples=300, deadline=None)
@given(states())
def test_every_reading_is_feasible_terminates_and_matches_its_statement(state):
    sc, p, v, cfg = state
    y = BackPressure(sc, cfg).decide(decision(p, v))
    assert y.shape == (sc.n, sc.n) and y.dtype == np.int64
    assert (y >= 0).all() and (np.diag(y) == 0).all()
    assert (y.sum(axis=1) <= v).all()  # only own idle vehicles: at most sum(v) moves, hence termination
    nbr = sc.neighbors(cfg.sim.neighbors)
    for j, i in zip(*np.nonzero(y)):
        assert j in nbr[i]  # origin j in Neighbor(destination i)
    np.testing.assert_array_equal(y, reference(sc, cfg, p, v))
    if cfg.sim.backpressure_pull == "waiting":
        assert (y.sum(axis=0) <= p).all()  # one vehicle per waiting passenger, none to nodes without
    # no positive score is left: recompute the final levels from y
    out, into = y.sum(axis=1), y.sum(axis=0)
    own = v - out
    waiting = p - into
    level = own + np.maximum(into - p, 0)
    f = lambda x: f_of(cfg.sim.backpressure_f, cfg.sim.backpressure_scale_miles, x)  # noqa: E731
    for i in range(sc.n):
        for j in nbr[i]:
            if own[j] == 0:
                continue
            if cfg.sim.backpressure_pull == "waiting":
                continue  # below
            to = 0.0 if waiting[i] > 0 else f(level[i] + (1 if cfg.sim.backpressure_pull == "all" else 0))
            assert f(level[j]) - to - sc.dist[j, i] <= 1e-12
    if cfg.sim.backpressure_pull == "waiting":  # a node left waiting had no positive score when it was given up,
        for i in np.flatnonzero(waiting > 0):  # and spares only shrink afterwards
            assert all(f(own[j]) - sc.dist[j, i] <= 0 for j in nbr[i] if own[j] > 0)
    if cfg.sim.backpressure_pull == "all" and y.sum():
        # the descent: Phi falls by more than the empty miles driven
        s0 = v - p
        s1 = s0 - out + into
        miles = float((y * sc.dist).sum())
        drop = potential(cfg.sim.backpressure_f, cfg.sim.backpressure_scale_miles, s0) - potential(
            cfg.sim.backpressure_f, cfg.sim.backpressure_scale_miles, s1)
        assert drop > miles - 1e-9


@pytest.mark.parametrize("pull, f", VARIANTS)
def test_kernel_matches_the_statement_on_many_states(pull, f):
    """A seeded sweep: the transitions that matter (a queue just covered...) are rare in a few examples."""
    rng = np.random.default_rng(PULLS.index(pull) * 10 + SHAPES.index(f))
    moved = 0
    for _ in range(300):
        n = int(rng.integers(2, 7))
        sc = random_scenario(int(rng.integers(0, 10_000)), n=n)
        v = rng.integers(0, 16, n)
        p = rng.integers(0, 4, n)
        p[v > 0] = 0
        cfg = config_(pull, f, float(rng.choice([0.05, 0.25, 0.5, 1.0, 2.0, 5.0])), int(rng.integers(1, n)))
        y = BackPressure(sc, cfg).decide(decision(p, v))
        np.testing.assert_array_equal(y, reference(sc, cfg, p, v))
        moved += int(y.sum() > 0)
    assert moved > 30


def test_termination_on_a_large_state():
    sc = random_scenario(5, n=20)
    rng = np.random.default_rng(1)
    v = rng.integers(0, 400, 20)
    p = np.where(rng.random(20) < 0.3, rng.integers(1, 50, 20), 0)
    v[p > 0] = 0
    for pull, f in VARIANTS:
        for beta in (0.1, 1.0, 10.0):
            y = BackPressure(sc, config_(pull, f, beta)).decide(decision(p, v))
            assert (y.sum(axis=1) <= v).all() and (np.diag(y) == 0).all()


@pytest.mark.parametrize("pull, f", VARIANTS)
@pytest.mark.parametrize("beta", [0.5, 2.0])
def test_compiled_and_python_paths_agree(pull, f, beta):
    sc = random_scenario(8, n=6, fleet=40, max_tt=300, rate=0.6)
    pol = BackPressure(sc, config_(pull, f, beta, k=3))
    arr = [sample_episode(sc.lam, 4000, episode_seed_sequence(2, e)) for e in range(3)]
    fast = run_episodes(sc, pol, arr, 4000, 100, compiled=True)
    slow = run_episodes(sc, pol, arr, 4000, 100, compiled=False)
    for a, b in zip(fast, slow):
        assert a.scalars() == b.scalars()
        np.testing.assert_array_equal(a.samples_p, b.samples_p)
    assert sum(r.rebalance_trips for r in fast) > 0


# ------------------------------------------------------------ settings
def test_invalid_settings_are_clear_errors():
    sc = line(10)
    unchecked = P.policy_config()  # settings that bypass the schema (model_copy does not validate)
    for key, bad, message in (("backpressure_pull", "everyone", "backpressure_pull must be one of waiting, all, "
                               "all_before"), ("backpressure_f", "cubic", "backpressure_f must be one of log, linear, "
                               "sqrt"), ("backpressure_scale_miles", 0.0, "backpressure_scale_miles")):
        cfg = dataclasses.replace(unchecked, sim=unchecked.sim.model_copy(update={key: bad}))
        with pytest.raises(UserError, match=message):
            BackPressure(sc, cfg)
        with pytest.raises(UserError, match=f"sim.{key}"):  # and the params file refuses them first
            config.validate(P.raw({f"sim.{key}": bad}))


KEYS = ("backpressure_pull", "backpressure_f", "backpressure_scale_miles")
#: The reading params.yaml selects.
CHOSEN = label(*(P.BASE["sim"][k] for k in KEYS))


def test_the_readings_are_distinct_and_include_the_params_reading():
    assert len({r["label"] for r in READINGS}) == len(READINGS)
    for r in READINGS:
        assert set(r) == {*KEYS, "label"}
        assert r["backpressure_pull"] in PULLS and r["backpressure_f"] in SHAPES
        assert r["backpressure_scale_miles"] > 0
    assert CHOSEN in {r["label"] for r in READINGS}


# ------------------------------------------------- the paper's test episode
# trips, EVMT per trip, average wait (Tables 1-2)
PAPER = {1000: (35362, 0.55, 0.75), 600: (19418, 0.53, 19.92)}


def paper_scenario() -> Scenario:
    """The paper's 20 zones: its distances, lambda = 1 / the authors' mean interarrival, t = d at 10 mph."""
    ids, dist = read_matrix_csv(PAPER_DIR / "distance_miles_20_zones.csv")
    with open(PAPER_DIR / "mean_interarrival_s_63_zones.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    col = {int(c): a for a, c in enumerate(rows[0][1:])}
    table = {int(r[0]): r[1:] for r in rows[1:]}
    n = len(ids)
    lam = np.zeros((n, n))
    for a, i in enumerate(ids):
        for b, j in enumerate(ids):
            cell = table[i][col[j]]
            if a != b and cell != "NA":
                lam[a, b] = 1.0 / float(cell)
    tt = np.rint(dist / 10.0 * 3600).astype(np.int64)
    off = ~np.eye(n, dtype=bool)
    tt[off] = np.maximum(tt[off], 1)
    np.fill_diagonal(tt, 0)
    return Scenario(zone_ids=tuple(ids), names=tuple(map(str, ids)), lam=lam, tt=tt, dist=dist,
                    speed_mph=10.0, source="paper")


@pytest.mark.slow
def test_the_default_is_the_reading_closest_to_the_paper_on_its_episode():
    sc = paper_scenario()
    arr = paper_episode(sc.lam, 36_000)
    assert arr.count == 46_377

    def distance(r):  # mean absolute log-ratio over trips, EVMT per trip and wait at both fleets
        out = []
        for m, ref in PAPER.items():
            s = sc.with_fleet(m)
            cfg = config_(r["backpressure_pull"], r["backpressure_f"], r["backpressure_scale_miles"])
            res = run_episodes(s, BackPressure(s, cfg), [arr], 36_000, 100)[0]
            got = (res.rebalance_trips, res.avg_evmt_per_trip, res.avg_wait_min)
            out += [abs(math.log(max(g, 1e-9) / x)) for g, x in zip(got, ref)]
        return sum(out) / len(out)

    scores = {r["label"]: distance(r) for r in READINGS}
    assert min(scores, key=scores.get) == CHOSEN
    assert scores[CHOSEN] < 0.4 < scores["waiting, log, beta=1 mi"]
