"""Small scenarios and hand-made arrivals for tests (not used by the pipeline)."""

from __future__ import annotations

import numpy as np

from sim.arrivals import Arrivals
from sim.scenario import Scenario


def random_scenario(seed: int, n: int = 4, fleet: int = 20, max_tt: int = 120, rate: float = 0.2) -> Scenario:
    """n zones with random rates (total ``rate`` per second), travel times 1..max_tt s and distances."""
    rng = np.random.default_rng(seed)
    lam = rng.random((n, n)) * (rng.random((n, n)) < 0.8)
    np.fill_diagonal(lam, 0.0)
    if lam.sum() == 0:
        lam[0, 1] = 1.0
    lam *= rate / lam.sum()
    tt = rng.integers(1, max_tt + 1, size=(n, n))
    np.fill_diagonal(tt, 0)
    dist = np.round(tt / 360.0 + rng.random((n, n)) * 0.05, 4)
    np.fill_diagonal(dist, 0.0)
    return Scenario(
        zone_ids=tuple(range(1, n + 1)), names=tuple(f"z{i}" for i in range(1, n + 1)), lam=lam,
        tt=tt.astype(np.int64), dist=dist, speed_mph=10.0, fleet=fleet, source=f"random-{seed}",
    )


def line_scenario(tt: list[list[int]], fleet: int, lam: float = 0.1) -> Scenario:
    """A hand-made network: the given travel times, d_ij = t_ij / 100 miles, uniform rates."""
    tt_a = np.array(tt, dtype=np.int64)
    n = len(tt_a)
    lam_a = np.full((n, n), lam / max(n * (n - 1), 1))
    np.fill_diagonal(lam_a, 0.0)
    return Scenario(
        zone_ids=tuple(range(1, n + 1)), names=tuple(f"z{i}" for i in range(1, n + 1)), lam=lam_a,
        tt=tt_a, dist=tt_a / 100.0, speed_mph=36.0, fleet=fleet, source="hand-made",
    )


def arrivals(rows: list[tuple[int, int, int]]) -> Arrivals:
    """Arrivals from (step, origin, destination) triples, sorted by step (stable)."""
    rows = sorted(rows, key=lambda r: r[0])
    a = np.array(rows, dtype=np.int32).reshape(-1, 3)
    return Arrivals(time=a[:, 0].copy(), origin=a[:, 1].copy(), dest=a[:, 2].copy())


def paper_like_scenario(fleet: int = 1000, speed_mph: float = 10.0, expected_arrivals: float = 46_472,
                        horizon_s: int = 36_000, deterrence_miles: float = 2.0) -> Scenario:
    """The paper's 20 Midtown zones with a gravity-model demand (a test fixture, not the pipeline's demand).

    d is the paper's distance table, t = round(d / speed * 3600) (>= 1 s), and
    lambda_ij is proportional to the origin's 8-9 AM pickups (the paper's
    demand table) times exp(-d_ij / deterrence), scaled so that
    ``expected_arrivals`` (the sample city's 10-hour mean) arrive in ``horizon_s``.
    """
    import csv

    from common.io import read_matrix_csv
    from common.paths import PAPER_DIR

    ids, dist = read_matrix_csv(PAPER_DIR / "distance_miles_20_zones.csv")
    with open(PAPER_DIR / "zone_demand_8to9am_weekdays_dec1to21_2019.csv", newline="") as f:
        demand = {int(r["LocationID"]): float(r["pickups"]) for r in csv.DictReader(f)}
    pickups = np.array([demand[i] for i in ids])
    w = np.exp(-dist / deterrence_miles)
    np.fill_diagonal(w, 0.0)
    w /= w.sum(axis=1, keepdims=True)
    lam = (pickups / pickups.sum() * expected_arrivals / horizon_s)[:, None] * w
    tt = np.rint(dist / speed_mph * 3600.0).astype(np.int64)
    off = ~np.eye(len(dist), dtype=bool)
    tt[off] = np.maximum(tt[off], 1)
    np.fill_diagonal(tt, 0)
    return Scenario(
        zone_ids=tuple(ids), names=tuple(f"zone {i}" for i in ids), lam=lam, tt=tt, dist=dist,
        speed_mph=float(speed_mph), fleet=int(fleet), source="paper-like",
    )


def draw_post_matching(draw, st, n: int, v_max: int, p_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(idle vehicles v, waiting passengers p) of n nodes after matching, drawn with hypothesis:
    a node has waiting passengers or idle vehicles, not both."""
    v = np.array(draw(st.lists(st.integers(0, v_max), min_size=n, max_size=n)), np.int64)
    p = np.array(draw(st.lists(st.integers(0, p_max), min_size=n, max_size=n)), np.int64)
    p[v > 0] = 0
    return v, p


def random_policy(seed: int):
    """A decision rule for property tests: from each node, a random number (up to its idle vehicles)
    of vehicles, each to a random other node; ``decide(sim)`` for a one-episode BatchSim."""
    rng = np.random.default_rng(seed)

    def decide(sim):
        n, v = sim.n, sim.v[0]
        y = np.zeros((n, n), np.int64)
        for i in range(n):
            for _ in range(int(rng.integers(0, v[i] + 1))):
                j = int(rng.integers(0, n - 1))
                y[i, j + (j >= i)] += 1
        return y

    return decide


def with_bins(scenario: Scenario, bins: tuple[tuple[int, int], ...], bin_lam: np.ndarray) -> Scenario:
    """``scenario`` with time bins: ``bin_lam[b]`` in bin b ([start, end) seconds after midnight), ``lam``
    their length-weighted mean as the demand-model contract has it (one bin: ``bin_lam[0]`` alone)."""
    from dataclasses import replace

    from common.contracts.demand_model import mean_rate

    bin_lam = np.asarray(bin_lam, dtype=np.float64)
    if len(bins) < 2:
        return replace(scenario, lam=bin_lam[0], bins=tuple(bins), bin_lam=None)
    return replace(scenario, lam=mean_rate(bins, bin_lam), bins=tuple(bins), bin_lam=bin_lam)


def hourly_day(scenario: Scenario, start_h: int = 6, end_h: int = 22) -> Scenario:
    """``scenario`` over a day of hourly bins from ``start_h`` to ``end_h`` (a test fixture, not the pipeline's
    profile): its rates times a two-peak weekday shape (8-9 AM and 6 PM) of mean 1, so the day's mean
    rate is ``scenario.lam``."""
    hours = np.arange(start_h, end_h) + 0.5
    shape = 0.6 + 0.8 * np.exp(-(((hours - 8.5) / 1.5) ** 2)) + 0.7 * np.exp(-(((hours - 18.0) / 1.5) ** 2))
    shape /= shape.mean()
    bins = tuple((3600 * h, 3600 * (h + 1)) for h in range(start_h, end_h))
    return with_bins(scenario, bins, shape[:, None, None] * scenario.lam[None])
