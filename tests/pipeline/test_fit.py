"""Fit stage: interarrival gaps per day, ties, tests, dispersion, selection."""

from __future__ import annotations

import datetime as dt

import numpy as np
import polars as pl
import pytest

from common.errors import UserError
from pipeline.fit import dispersion, exponential_tests, fit_zones, gaps_by_day, qq_points
from tests import params as P

WINDOW = ["08:00", "09:00"]
DAYS = [dt.date(2019, 12, d) for d in (2, 3, 4, 5, 6, 9, 10, 11, 12, 13, 16, 17, 18, 19, 20)]


def test_gaps_never_cross_days_and_count_ties():
    times = np.array([10, 20, 20, 50, 5, 65])
    days = np.array([0, 0, 0, 0, 1, 1])
    gaps, same = gaps_by_day(times, days, None)
    assert [g.tolist() for g in gaps] == [[10, 0, 30], [60]]
    assert same == 1
    jitter = np.array([0.5, 0.1, 0.9, 0.0, 0.0, 0.0])
    gaps, same = gaps_by_day(times, days, jitter)
    assert same == 1
    assert np.allclose(gaps[0], [9.6, 0.8, 29.1])  # 10.5, 20.1, 20.9, 50.0
    assert (np.concatenate(gaps) > 0).all()


def test_dispersion_known_answer():
    # Two days, 2-minute window: per-minute counts [2, 0] and [1, 1].
    t = np.array([5, 30, 10, 70])
    day = np.array([0, 0, 1, 1])
    out = dispersion(t, day, n_days=2, window_s=120)
    counts = np.array([2, 0, 1, 1])
    assert out["minute_count_mean"] == pytest.approx(1.0)
    assert out["dispersion_index"] == pytest.approx(counts.var(ddof=1) / counts.mean())


def test_tests_accept_exponential_and_reject_regular():
    rng = np.random.default_rng(1)
    good = exponential_tests(rng.exponential(30.0, 2000))
    assert good["ks_pvalue"] > 0.01 and good["ad_stat"] < good["ad_crit_5pct"] * 1.5
    regular = exponential_tests(np.full(500, 30.0) + rng.uniform(-1, 1, 500))
    assert regular["ks_pvalue"] < 0.01 and regular["ad_stat"] > regular["ad_crit_5pct"]


def test_qq_points_of_exact_quantiles():
    p = (np.arange(1, 101) - 0.5) / 100
    x = -10.0 * np.log1p(-p)
    pp, theo, emp = qq_points(x, 100)
    assert np.allclose(emp, x)
    assert np.allclose(theo, x * x.mean() / 10.0)  # exponential quantiles at the sample mean


def poisson_trips(rates_per_hour: dict[int, float], seed=0) -> pl.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for zone, rate in rates_per_hour.items():
        for day in DAYS:
            n = rng.poisson(rate)
            for s in np.sort(rng.integers(0, 3600, n)):
                t = dt.datetime.combine(day, dt.time(8)) + dt.timedelta(seconds=int(s))
                rows.append({"pickup": t, "PULocationID": zone, "DOLocationID": 236, "date": day})
    return pl.DataFrame(rows)


def zones_table(ids, isolated=()):
    return pl.DataFrame({"LocationID": ids, "zone": [f"z{i}" for i in ids], "in_network": [i not in isolated for i in ids]})


def test_fit_zones_selection_flags_and_rates():
    trips = poisson_trips({236: 300, 237: 120, 161: 120, 211: 2, 103: 500})
    zones = zones_table([236, 237, 161, 211, 103, 4], isolated=(103,))
    table, daily, qq, sel = fit_zones(trips, zones, P.section("fit", top_zones=3), seed=0, window=WINDOW)
    # 103 is outside the network: never selected even with the most pickups; ties broken by ID.
    assert sel["zones"][0] == 236 and 103 not in table["LocationID"].to_list()
    assert set(sel["zones"]) == {236, 237, 161}
    assert sel["days"] == [d.isoformat() for d in DAYS]
    row = table.filter(pl.col("LocationID") == 236).row(0, named=True)
    assert row["rate_per_hour"] == pytest.approx(row["pickups"] / 15)
    assert row["mean_interarrival_s"] == pytest.approx(12.0, rel=0.1)
    assert row["flag"] == "ok" and 0.5 < row["dispersion_index"] < 1.5
    assert table.filter(pl.col("LocationID") == 211)["flag"].item() == "too_few_arrivals"
    z4 = table.filter(pl.col("LocationID") == 4).row(0, named=True)
    assert z4["pickups"] == 0 and z4["flag"] == "too_few_arrivals"
    assert daily.filter(pl.col("LocationID") == 236).height == 15
    assert set(qq["LocationID"].unique().to_list()) == {236, 237, 161}
    # Deterministic, including the seeded jitter.
    again = fit_zones(trips, zones, P.section("fit", top_zones=3), seed=0, window=WINDOW)
    assert again[0].equals(table) and again[2].equals(qq)


def test_top_zones_all_keeps_every_zone_of_the_network():
    trips = poisson_trips({236: 300, 237: 120, 161: 120, 211: 2, 103: 500})
    zones = zones_table([236, 237, 161, 211, 103, 4], isolated=(103,))
    _, _, _, sel = fit_zones(trips, zones, P.section("fit", top_zones="all"), seed=0, window=WINDOW)
    # every connected zone (103 is outside the network), busiest first
    assert set(sel["zones"]) == {236, 237, 161, 211, 4} and sel["zones"][0] == 236 and sel["zones"][-2:] == [211, 4]
    assert sel["pickups"] == sorted(sel["pickups"], reverse=True) and sel["top_zones"] == "all"


def test_too_many_top_zones_is_an_error():
    trips = poisson_trips({236: 50})
    with pytest.raises(UserError, match="fit.top_zones is 20"):
        fit_zones(trips, zones_table([236, 237]), P.section("fit", top_zones=20), seed=0, window=WINDOW)


def test_a_qq_table_cut_mid_line_is_one_line_naming_it(tmp_path):
    """A qq.csv cut short used to give a report without a word: its last row's missing values read as nulls."""
    from common.contracts.fits import QQ_DTYPES, _complete
    from common.io import read_table
    from common.errors import UserError

    path = tmp_path / "qq.csv"
    path.write_text("LocationID,date,p,exponential_s,empirical_s\n236,,0.5,4.1,4.0\n236,,0.6,5.2,5.0\n")
    whole = _complete(read_table(path, tuple(QQ_DTYPES), schema_overrides=QQ_DTYPES), path, ["p", "exponential_s",
                                                                                          "empirical_s"])
    assert whole.height == 2
    path.write_text("LocationID,date,p,exponential_s,empirical_s\n236,,0.5,4.1,4.0\n236,,0.6")
    with pytest.raises(UserError, match=r"qq.csv: 1 row\(s\) without a value in column 'exponential_s'"):
        _complete(read_table(path, tuple(QQ_DTYPES), schema_overrides=QQ_DTYPES), path, ["p", "exponential_s",
                                                                                   "empirical_s"])
