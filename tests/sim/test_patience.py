"""Impatient passengers (``sim.patience_s``): hand-computed abandonment, the extended invariants against
an independent reference, the null patience exactly today's model, params, reward and the evaluate stage."""

from __future__ import annotations

import csv
import json
from collections import deque

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.arrivals import (
    Arrivals,
    episode_seed_sequence,
    episode_streams,
    paper_episode,
    sample_arrivals,
    sample_episode,
)
from sim.core import BatchSim, InvariantError
from sim.state import AB_LEN, AB_NODE, AB_WAIT, GONE
from sim.policies.maxweight import MaxWeight
from sim.reference import run_reference
from sim.runner import run_compiled, run_episodes
from tests.helpers import REPO
from tests.scenarios import line_scenario, random_policy, random_scenario
from tests import params as P

TWO = [[0, 10], [10, 0]]
NO_MOVE = np.zeros((1, 2, 2), np.int64)


def _arrivals(rows) -> Arrivals:
    """(step, origin, destination, patience) rows, already in arrival order."""
    a = np.array(rows, dtype=float).reshape(-1, 4)
    return Arrivals(time=a[:, 0].astype(np.int32), origin=a[:, 1].astype(np.int32),
                    dest=a[:, 2].astype(np.int32), patience=a[:, 3].copy())


def _fields(r):
    return (r.arrivals, r.served, r.waiting_at_end, r.total_wait_s, r.served_wait_s, r.rebalance_trips,
            r.evmt_miles, r.occupied_miles, r.decisions, r.weighted_wait_s, r.samples_p.tobytes(),
            r.samples_v.tobytes())


# ------------------------------------------------------------------ known answers
def test_hand_computed_abandonment_with_one_vehicle():
    """One vehicle, two zones 10 s apart, no rebalancing; every wait and departure worked out by hand.

    A (t=0, 0->1) takes the vehicle at once; it reaches zone 1 at t=10. C (t=0, patience 9.5, deadline 10)
    and B (t=1, patience 9, deadline 11) wait at zone 1: C leaves at the start of step 10, before the
    vehicle arrives, and B, behind it in the queue, is matched at 10 with a wait of 9 = its patience. The
    vehicle reaches zone 0 at t=20, where E (t=12, patience 7.5, deadline 20) leaves first and D (t=13,
    patience 7, deadline 21) is matched with a wait of 7.
    """
    sc = line_scenario(TWO, fleet=1)
    sim = BatchSim(sc, 1, horizon_s=40, interval_s=20)
    sim.load(0, _arrivals([(0, 0, 1, 1e9), (0, 1, 0, 9.5), (1, 1, 0, 9.0), (12, 0, 1, 7.5), (13, 0, 1, 7.0)]))
    sim.check_invariants(0)
    assert sim.p.tolist() == [[0, 1]]
    sim.step(NO_MOVE)
    sim.check_invariants(0)
    # q[0] = 1 (C); q[1..9] = 2 (C, B); q[10], q[11] = 0; q[12] = 1 (E); q[13..19] = 2 (E, D)
    assert sim.st.last_area[0] == 1 + 9 * 2 + 1 + 7 * 2
    assert sim.last_abandoned.tolist() == [2] and sim.p.tolist() == [[0, 0]]  # C at 10, E at 20
    sim.step(NO_MOVE)
    sim.check_invariants(0)
    assert sim.last_abandoned.tolist() == [0] and sim.done[0]
    r = sim.result(0)
    assert (r.arrivals, r.served, r.abandoned, r.waiting_at_end) == (5, 3, 2, 0)
    assert r.served_wait_s == 0 + 9 + 7 and r.abandoned_wait_s == 10 + 8
    assert r.total_wait_s == 16 + 18 and r.abandoned_by_zone.tolist() == [1, 1]
    s = r.scalars()
    assert s["abandoned"] == 2 and s["abandon_rate"] == pytest.approx(0.4)
    assert r.occupied_miles == pytest.approx(0.3)


def test_no_vehicles_everyone_leaves_at_the_first_step_past_their_patience():
    """Deadline a + floor(tau) + 1: an integer patience 5 still counts the sixth second; 0 leaves at a + 1."""
    sc = line_scenario(TWO, fleet=0)
    sim = BatchSim(sc, 1, horizon_s=30, interval_s=10)
    sim.load(0, _arrivals([(2, 0, 1, 5.0), (3, 0, 1, 0.0), (4, 1, 0, 2.5), (6, 1, 0, np.inf), (8, 1, 0, 21.99),
                           (9, 0, 1, 21.0)]))
    while not sim.done[0]:
        sim.step(NO_MOVE)
        sim.check_invariants(0)
    r = sim.result(0)
    # leave at 8 (waited 6), 4 (1), 7 (3); never; 8 + 22 = 30 = T: never; 9 + 22 = 31: never
    assert r.abandoned == 3 and r.abandoned_by_zone.tolist() == [2, 1]
    assert r.abandoned_wait_s == 6 + 1 + 3
    assert r.waiting_at_end == 3 and r.served == 0
    assert r.total_wait_s == 10 + (30 - 6) + (30 - 8) + (30 - 9)
    assert r.samples_p.tolist() == [[0, 0], [1, 2], [1, 2]]  # at t = 0, 10, 20


def test_lazy_deletion_keeps_the_queue_order():
    """Three wait in line at zone 1 and a fourth behind them; the second leaves at t = 4 while the first is
    at the head. One vehicle shuttles 0 -> 1 (sent at 0, 20 and 40, there 10 s later): it takes the
    first at 10, then skips the one who left and takes the third at 30, and the fourth at 50."""
    sc = line_scenario(TWO, fleet=1)  # the vehicle starts at zone 0
    sim = BatchSim(sc, 1, horizon_s=60, interval_s=10)
    sim.load(0, _arrivals([(0, 1, 0, 1e9), (0, 1, 0, 3.0), (0, 1, 0, 1e9), (1, 1, 0, 1e9)]))
    go = np.array([[[0, 1], [0, 0]]])
    while not sim.done[0]:
        sim.step(go if int(sim.t[0]) in (0, 20, 40) else NO_MOVE)
        sim.check_invariants(0)
    r = sim.result(0)
    assert r.abandoned == 1 and r.abandoned_wait_s == 4 and r.abandoned_by_zone.tolist() == [0, 1]
    assert r.served == 3 and r.served_wait_s == 10 + 30 + 49 and r.waiting_at_end == 0
    assert r.total_wait_s == 4 + 89 and r.rebalance_trips == 3


def test_invariant_checks_see_abandonment():
    sc = random_scenario(2, n=3, fleet=2)
    sim = BatchSim(sc, 1, 600, 50)
    sim.load(0, sample_episode(sc.lam, 600, episode_seed_sequence(0, 0), patience_s=30.0))
    for _ in range(6):
        sim.step(np.zeros((1, 3, 3), np.int64))
    sim.check_invariants(0)
    left = sim.st.ab_count[0, AB_NODE:]
    assert left.sum() > 0
    sim.st.ab_count[0, AB_WAIT] += 1
    with pytest.raises(InvariantError, match="Little's law"):
        sim.check_invariants(0)
    sim.st.ab_count[0, AB_WAIT] -= 1
    i = int(np.argmax(left))
    left[i] -= 1
    with pytest.raises(InvariantError, match="not conserved"):
        sim.check_invariants(0)
    left[i] += 1
    j = int(np.flatnonzero(sim.st.ab[0, GONE] < 0)[0])
    sim.st.ab[0, GONE, j] *= -1  # one who left, flagged as matched at the same step
    with pytest.raises(InvariantError, match="flags"):
        sim.check_invariants(0)


# ------------------------------------------------------------------ properties
def reference_with_patience(scenario, arrivals: Arrivals, decide, horizon_s: int, interval_s: int) -> dict:
    """The dynamics with patience written the obvious way (a deque per zone, filtered every second),
    independently of the core's sorted deadlines and lazy deletion."""
    n = scenario.n
    tt, dist = scenario.tt.tolist(), scenario.dist.tolist()
    v = scenario.initial_vehicles().tolist()
    queues = [deque() for _ in range(n)]
    due: dict[int, list[int]] = {}
    tau = arrivals.patience.tolist()
    k = served = served_wait = left_wait = area = longest = 0
    left = [0] * n
    left_per_interval = []
    for t in range(horizon_s):
        if t >= 1 and (t - 1) % interval_s == 0:  # the interval run after the decision at t - 1
            left_per_interval.append(0)
        for i in range(n):  # wait t - a would exceed tau: leave before anything else happens at t
            stay = deque(p for p in queues[i] if t - p[0] <= p[2])
            for a, _, _ in (p for p in queues[i] if t - p[0] > p[2]):
                left[i] += 1
                left_wait += t - a
                left_per_interval[-1] += 1
            queues[i] = stay
        for j, c in enumerate(due.pop(t, [0] * n)):
            v[j] += c
        while k < arrivals.count and arrivals.time[k] == t:
            queues[arrivals.origin[k]].append((t, int(arrivals.dest[k]), tau[k]))
            k += 1
        for i in range(n):
            while queues[i] and v[i] > 0:
                a, j, _ = queues[i].popleft()
                v[i] -= 1
                served += 1
                served_wait += t - a
                longest = max(longest, t - a)
                due.setdefault(t + tt[i][j], [0] * n)[j] += 1
        if t % interval_s == 0:
            y = decide(t, [len(q) for q in queues], list(v))
            for i in range(n):
                for j in range(n):
                    if y[i][j]:
                        v[i] -= y[i][j]
                        due.setdefault(t + tt[i][j], [0] * n)[j] += y[i][j]
        area += sum(len(q) for q in queues)
    del dist
    longest = max([longest] + [horizon_s - 1 - a for q in queues for a, _, _ in q])
    return {"arrivals": k, "served": served, "abandoned": sum(left), "abandoned_by_zone": left,
            "waiting_at_end": sum(len(q) for q in queues), "total_wait_s": area, "served_wait_s": served_wait,
            "abandoned_wait_s": left_wait, "left_per_interval": left_per_interval,
            "longest_wait_s": longest}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000), n=st.integers(2, 5), fleet=st.integers(0, 20), horizon=st.integers(1, 600),
    interval=st.integers(1, 120), max_tt=st.integers(1, 90), rate=st.floats(0.01, 1.5),
    patience=st.floats(0.05, 400.0),
)
def test_conservation_littles_law_and_reference_agree_with_patience(seed, n, fleet, horizon, interval, max_tt,
                                                                     rate, patience):
    """Random networks, patience and valid decisions: at every decision arrivals = served + abandoned +
    waiting at every node and Little's law holds with the waits of those who left; an independent
    reference fed the same passengers and decisions gives identical counts and waits."""
    sc = random_scenario(seed, n=n, fleet=fleet, max_tt=max_tt, rate=rate)
    arr = sample_episode(sc.lam, horizon, episode_seed_sequence(seed, 0), patience_s=patience)
    sim = BatchSim(sc, 1, horizon, interval)
    sim.load(0, arr)
    sim.check_invariants(0)
    policy, log, left = random_policy(seed), {}, []
    while not sim.done[0]:
        y = policy(sim)
        log[int(sim.t[0])] = (sim.p[0].tolist(), sim.v[0].tolist(), y)
        sim.step(y[None])
        sim.check_invariants(0)
        left.append(int(sim.last_abandoned[0]))
    r = sim.result(0)
    assert r.arrivals == arr.count == r.served + r.abandoned + r.waiting_at_end
    assert sum(left) == r.abandoned == int(r.abandoned_by_zone.sum())

    def replay(t, p, v):
        p0, v0, y = log[t]
        assert (p, v) == (p0, v0), f"state differs from the core at t={t}"
        return y.tolist()

    ref = reference_with_patience(sc, arr, replay, horizon, interval)
    for key in ("arrivals", "served", "abandoned", "waiting_at_end", "total_wait_s", "served_wait_s",
                "abandoned_wait_s"):
        assert ref[key] == getattr(r, key), key
    assert ref["abandoned_by_zone"] == r.abandoned_by_zone.tolist()
    assert ref["left_per_interval"] == left[: len(ref["left_per_interval"])]


# ------------------------------------------------------------------ no patience: today's model
def test_patience_has_its_own_stream():
    """The passengers are the arrivals stream's alone, with or without patience; the patience is the same
    for the same episode, other for another one, exponential of the given mean."""
    lam = random_scenario(3, rate=4.0).lam
    ss = episode_seed_sequence(7, 2)
    plain = sample_arrivals(lam, 6000, episode_streams(episode_seed_sequence(7, 2))["arrivals"])
    none = sample_episode(lam, 6000, ss)
    with_p = sample_episode(lam, 6000, episode_seed_sequence(7, 2), patience_s=600.0)
    assert none.patience is None
    for key in ("time", "origin", "dest"):
        np.testing.assert_array_equal(getattr(none, key), getattr(plain, key))
        np.testing.assert_array_equal(getattr(with_p, key), getattr(plain, key))
    again = sample_episode(lam, 6000, episode_seed_sequence(7, 2), patience_s=600.0)
    np.testing.assert_array_equal(again.patience, with_p.patience)
    other = sample_episode(lam, 6000, episode_seed_sequence(7, 3), patience_s=600.0)
    assert not np.array_equal(other.patience[:100], with_p.patience[:100])
    tau = with_p.patience
    assert len(tau) == with_p.count > 20_000 and (tau >= 0).all()
    assert tau.mean() == pytest.approx(600.0, rel=0.03) and tau.std() == pytest.approx(600.0, rel=0.05)
    pe, pe_p = paper_episode(lam, 500), paper_episode(lam, 500, patience_s=60.0)
    assert pe.patience is None and pe_p.patience.shape == (pe.count,)
    np.testing.assert_array_equal(pe.time, pe_p.time)
    np.testing.assert_array_equal(pe.dest, pe_p.dest)


@pytest.mark.parametrize("fleet", [400, 12])
def test_null_patience_is_the_plain_model_and_a_long_one_changes_nothing(fleet):
    """Without patience the core gives exactly the pure-Python reference (which has no patience at all);
    a patience of 1e9 s gives results identical to none; so does one just long enough for the longest
    wait of the episode, whose deadlines the core tracks (flags and skips) though none comes, while one
    second less makes at least one rider leave."""
    from sim.reference import maxweight_reference

    sc = random_scenario(4, n=5, fleet=fleet, max_tt=200, rate=0.5)
    pol = MaxWeight(sc, P.policy_config(neighbors=3))
    arr = [sample_episode(sc.lam, 3000, episode_seed_sequence(9, e)) for e in range(3)]
    none = run_episodes(sc, pol, arr, 3000, 100)
    for a, r in zip(arr, none):
        ref = run_reference(sc, a, maxweight_reference(pol.nbr), 3000, 100)
        for key in ("arrivals", "served", "waiting_at_end", "total_wait_s", "served_wait_s", "rebalance_trips"):
            assert ref[key] == getattr(r, key), key
        assert r.abandoned == 0 and not r.patience
        assert "abandoned" not in r.scalars() and "abandon_rate" not in r.scalars()
    long = run_episodes(sc, pol, [a._replace(patience=np.full(a.count, 1e9)) for a in arr], 3000, 100)
    assert [_fields(r) for r in long] == [_fields(r) for r in none]
    assert all(r.patience and r.abandoned == 0 for r in long)
    if fleet == 400:
        for a, r in zip(arr, none):
            forever = a._replace(patience=np.full(a.count, np.inf))
            longest = reference_with_patience(sc, forever, maxweight_reference(pol.nbr), 3000, 100)["longest_wait_s"]
            assert 0 < longest < 1000
            for tau, lost in ((longest, False), (longest - 1, True)):
                sim = BatchSim(sc, 1, 3000, 100)
                sim.load(0, a._replace(patience=np.full(a.count, float(tau))))
                assert sim.st.ab_count[0, AB_LEN] > 0.5 * a.count
                run_compiled(sim, pol)
                sim.check_invariants(0)
                got = sim.result(0)
                assert (got.abandoned > 0) == lost
                if not lost:
                    assert _fields(got) == _fields(r)
    else:  # too few vehicles: with a finite patience riders leave, and the results say so
        finite = run_episodes(sc, pol, [sample_episode(sc.lam, 3000, episode_seed_sequence(9, e), 60.0)
                                        for e in range(3)], 3000, 100)
        assert all(r.abandoned > 0 and r.scalars()["abandoned"] == r.abandoned for r in finite)


def test_batched_with_patience_equals_one_at_a_time_and_slots_reload_clean():
    sc = random_scenario(4, n=5, fleet=10, max_tt=200, rate=0.5)
    pol = MaxWeight(sc, P.policy_config(neighbors=3))
    arr = [sample_episode(sc.lam, 2000, episode_seed_sequence(5, e), 90.0) for e in range(4)]
    batch = run_episodes(sc, pol, arr, 2000, 100)
    alone = [run_episodes(sc, pol, [a], 2000, 100)[0] for a in arr]
    def key(r):
        return (*_fields(r), r.abandoned, r.abandoned_wait_s, r.abandoned_by_zone.tolist())

    assert [key(r) for r in batch] == [key(r) for r in alone]
    assert len({r.abandoned for r in batch}) > 1
    # a slot that held an episode with patience, reloaded with one without, is the plain model again
    sim = BatchSim(sc, 1, 2000, 100)
    for a in (arr[0], arr[1]._replace(patience=None)):
        sim.load(0, a)
        while not sim.done[0]:
            sim.step(np.zeros((1, sc.n, sc.n), np.int64))
    plain = BatchSim(sc, 1, 2000, 100)
    plain.load(0, arr[1]._replace(patience=None))
    while not plain.done[0]:
        plain.step(np.zeros((1, sc.n, sc.n), np.int64))
    assert _fields(sim.result(0)) == _fields(plain.result(0)) and sim.result(0).abandoned == 0


def test_a_bad_patience_array_is_refused():
    sc = line_scenario(TWO, fleet=1)
    sim = BatchSim(sc, 1, 40, 20)
    for tau in ([np.nan], [-1.0], [1.0, 2.0]):
        with pytest.raises(ValueError, match="patience"):
            sim.load(0, Arrivals(np.array([3], np.int32), np.array([0], np.int32), np.array([1], np.int32),
                                 np.array(tau)))


# ------------------------------------------------------------------ params, reward, training spec
@pytest.mark.parametrize("path, value", [("sim.patience_s", 0), ("sim.patience_s", -5.0),
                                         ("sim.patience_s", "600"), ("reward.abandon_weight", -1.0)])
def test_bad_values_are_one_line_errors_naming_the_key(path, value):
    import config as params
    from common.errors import UserError

    with pytest.raises(UserError, match=f"'{path}'") as ei:
        params.validate(P.raw({path: value}))
    assert "\n" not in str(ei.value)


def test_patience_params_and_the_training_spec():
    import config as params
    from sim.env import RebalanceVectorEnv
    from sim.ppo.settings import spec_for as spec_from_params

    default = params.validate(P.raw({"sim.patience_s": None}))
    assert default.sim.patience_s is None and default.reward.abandon_weight == 0.0
    spec = spec_from_params(default, 1000)
    assert "patience_s" not in spec.kwargs() and "abandon_weight" not in spec.kwargs()  # digests unchanged
    raw = P.raw({"sim.patience_s": 600})  # an integer is a number of seconds too
    raw["reward"]["abandon_weight"] = 2.5
    p = params.validate(raw)
    spec = spec_from_params(p, 1000)
    assert spec.kwargs()["patience_s"] == 600 and spec.kwargs()["abandon_weight"] == 2.5
    sc = random_scenario(4, n=4, fleet=8)
    kw = {**spec.kwargs(), "neighbors": 2, "horizon_s": 500, "dispatch_ratio": 0.5}
    env = RebalanceVectorEnv(2, scenario=sc, fleet=8, **kw)
    assert env.patience_s == 600 and env.enc.objective.abandon_weight == 2.5


def test_episode_rewards_charge_the_abandoned_and_sum_to_the_cost():
    """-w per rider who left in the interval: the rewards sum to -episode_cost(wait, EVMT, abandoned)."""
    from sim.env import RebalanceEnv, RebalanceVectorEnv

    sc = random_scenario(4, n=5, fleet=6, max_tt=300, rate=0.3)
    kw = {"scenario": sc, "fleet": 6, "alpha": 3.0, "neighbors": 2, "horizon_s": 2000, "patience_s": 120.0,
          "evmt_unit": "miles", "queue_weights": "none"}
    env = RebalanceVectorEnv(2, abandon_weight=4.0, **kw)
    flat = RebalanceVectorEnv(2, **kw)
    env.reset(seed=5)
    flat.reset(seed=5)
    rng = np.random.default_rng(0)
    total, left = np.zeros(2), np.zeros(2)
    for _ in range(20):
        a = rng.integers(0, 3, size=(2, sc.n))
        _, rew, _, trunc, info = env.step(a)
        _, rew0, *_ = flat.step(a)
        np.testing.assert_allclose(rew, rew0 - 4.0 * info["abandoned"], rtol=1e-6)  # same episodes
        total += env.enc.reward(info["queue"], info["evmt"], info["abandoned"])
        left += info["abandoned"]
        if trunc.any():
            ep = info["episode"]
            break
    obj = env.enc.objective
    for b in range(2):
        assert ep["abandoned"][b] == left[b] > 0
        cost = obj.episode_cost(ep["total_wait_min"][b] * 60.0, ep["evmt_miles"][b], ep["abandoned"][b])
        assert -total[b] == pytest.approx(cost, rel=1e-9) and ep["r"][b] == pytest.approx(total[b], rel=1e-12)
    one = RebalanceEnv(abandon_weight=4.0, **kw)
    one.reset(seed=1)
    info = {}
    while "episode_result" not in info:
        *_, info = one.step(np.zeros(sc.n, np.int64))
    assert info["episode_result"]["abandoned"] >= 0 and "abandon_rate" in info["episode_result"]


# ------------------------------------------------------------------ the evaluate stage
@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    from sim import evaluate
    from sim.scenario import write_model_dir

    root = tmp_path_factory.mktemp("patience")
    model = write_model_dir(random_scenario(31, n=5, rate=0.4, max_tt=300), root / "model")
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    raw["sim"].update(horizon_s=1500, neighbors=3, dispatch_ratio=0.5)
    raw["eval"].update(episodes=3, fleets=[60, 25], policies=["MaxWeight", "Proportional", "None"])
    if "ray" in raw:
        raw["ray"]["workers"] = 1  # no Ray for a test this small

    def run(name, patience):
        raw["sim"]["patience_s"] = patience
        params = root / f"{name}.yaml"
        params.write_text(yaml.safe_dump(raw))
        out = root / name
        evaluate.main(["--params", str(params), "--model-dir", str(model), "--out", str(out)])
        return out, json.loads((out / "metrics.json").read_text())

    return {"finite": run("finite", 600.0), "none": run("none", None), "long": run("long", 1e9)}


def test_evaluate_reports_abandonment_for_every_fleet_and_policy(stage):
    out, met = stage["finite"]
    assert met["settings"]["patience_s"] == 600.0
    lost = 0
    for fleet, entry in met["fleets"].items():
        assert list(entry) == ["MaxWeight", "Proportional", "None"], fleet
        for name, m in entry.items():
            for key in ("abandoned", "abandon_rate"):
                assert m[key] is not None and key in m["ci95"], (fleet, name, key)
                assert key in m["paper_episode"], (fleet, name, key)
            assert m["served"] + m["abandoned"] + m["waiting_at_end"] == pytest.approx(m["arrivals"], abs=1e-4)
            assert 0 <= m["abandon_rate"] <= 1
            lost += m["abandoned"]
    assert lost > 0
    with open(out / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 3 * 3
    for r in rows:  # exactly, episode by episode
        assert int(r["served"]) + int(r["abandoned"]) + int(r["waiting_at_end"]) == int(r["arrivals"])
        assert float(r["abandon_rate"]) == int(r["abandoned"]) / int(r["arrivals"])


def test_evaluate_without_patience_keeps_its_keys_and_a_very_long_patience_its_numbers(stage):
    _, none = stage["none"]
    _, long = stage["long"]
    _, finite = stage["finite"]
    text = json.dumps(none)
    assert "abandon" not in text and "patience_s" not in none["settings"]

    def strip(met):
        met = json.loads(json.dumps(met))
        met["settings"].pop("patience_s", None)
        for entry in met["fleets"].values():
            for m in entry.values():
                for d in (m, m["ci95"], m["paper_episode"]):
                    d.pop("abandoned", None)
                    d.pop("abandon_rate", None)
        return met

    assert strip(long) == none
    assert long["fleets"]["25"]["None"]["abandoned"] == 0
    # the same passengers with or without patience (common random numbers)
    for fleet in none["fleets"]:
        for name in none["fleets"][fleet]:
            assert finite["fleets"][fleet][name]["arrivals"] == none["fleets"][fleet][name]["arrivals"]


def test_the_report_shows_abandonment_only_with_patience(stage):
    from reports.report_results import abandonment_section

    _, met = stage["finite"]
    section = abandonment_section(met)
    assert len(section["rows"]) == 2 * 3 and section["patience_s"] == 600.0
    assert str(section["figure"]).startswith("<svg")
    assert abandonment_section(stage["none"][1]) is None
