"""pipeline.samplecity: the offline sample city, checked the way the pipeline will read it.

The cleaning rules are re-implemented here independently (polars), straight from the paper's
appendix, so that the calibration is checked against the rules rather than against the
generator's own bookkeeping.

Tests named ``test_consistency_...`` only check that the sample city reproduces the figures it
was tuned or built to reproduce (the paper's funnel, demand table, distance table, the authors'
published pair counts and arrival rates, the zone-236 gaps): they show the generator is
consistent with its calibration, not that the figures are true of real data. The other tests check properties the calibration does not force
(determinism, schema, geometry validity, formats, scaling).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import stats

from pipeline import geo
from pipeline.samplecity import generate
from pipeline.samplecity.funnel import category_sizes
from common.errors import UserError
from tests import params as P
from tests.helpers import PAPER_DIR, REAL_DIR, REPO, requires_real

ROWS = 400_000
PAPER_FUNNEL = [6_896_317, 294_597, 255_183, 237_727, 200_761]
MANHATTAN = [  # the TLC lookup's Manhattan LocationIDs (69)
    4, 12, 13, 24, 41, 42, 43, 45, 48, 50, 68, 74, 75, 79, 87, 88, 90, 100, 103, 104, 105, 107, 113, 114,
    116, 120, 125, 127, 128, 137, 140, 141, 142, 143, 144, 148, 151, 152, 153, 158, 161, 162, 163, 164, 166,
    170, 186, 194, 202, 209, 211, 224, 229, 230, 231, 232, 233, 234, 236, 237, 238, 239, 243, 244, 246, 249,
    261, 262, 263,
]
TLC_COLUMNS = [
    ("VendorID", pa.int64()), ("tpep_pickup_datetime", pa.timestamp("us")),
    ("tpep_dropoff_datetime", pa.timestamp("us")), ("passenger_count", pa.float64()),
    ("trip_distance", pa.float64()), ("RatecodeID", pa.float64()), ("store_and_fwd_flag", pa.string()),
    ("PULocationID", pa.int64()), ("DOLocationID", pa.int64()), ("payment_type", pa.int64()),
    ("fare_amount", pa.float64()), ("extra", pa.float64()), ("mta_tax", pa.float64()),
    ("tip_amount", pa.float64()), ("tolls_amount", pa.float64()), ("improvement_surcharge", pa.float64()),
    ("total_amount", pa.float64()), ("congestion_surcharge", pa.float64()), ("airport_fee", pa.float64()),
]
FILES = ("trips.parquet", "taxi_zones.zip", "taxi_zone_lookup.csv")


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def city(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("city")
    return out, generate(out, rows=ROWS, seed=0)


@pytest.fixture(scope="module")
def zones(city):
    import geopandas as gpd

    return gpd.read_file(f"zip://{city[0] / 'taxi_zones.zip'}")


@pytest.fixture(scope="module")
def lookup(city) -> pd.DataFrame:
    return pd.read_csv(city[0] / "taxi_zone_lookup.csv", keep_default_na=False)


def paper_demand() -> dict[int, int]:
    df = pd.read_csv(PAPER_DIR / "zone_demand_8to9am_weekdays_dec1to21_2019.csv")
    return dict(zip(df["LocationID"], df["pickups"]))


def paper_top20() -> list[int]:
    return [int(c) for c in pd.read_csv(PAPER_DIR / "distance_miles_20_zones.csv", index_col=0).columns]


def published_trips() -> pd.DataFrame:
    """The authors' 63 x 63 weekday trips N_ij = 54,000 s / mean interarrival (NaN: unpublished)."""
    df = pd.read_csv(PAPER_DIR / "mean_interarrival_s_63_zones.csv", index_col=0)
    df.columns = df.columns.astype(int)
    return (15 * 3600 / df).round()


def funnel(trips: Path, lookup_csv: Path) -> dict[str, pl.LazyFrame]:
    """The appendix's filters, in order, on a TLC trips file."""
    lk = pd.read_csv(lookup_csv, keep_default_na=False)
    man = lk.loc[lk["Borough"] == "Manhattan", "LocationID"].tolist()
    raw = pl.scan_parquet(trips)
    pickup = pl.col("tpep_pickup_datetime")
    window = raw.filter(pickup.dt.hour() == 8)
    manhattan = window.filter(pl.col("PULocationID").is_in(man) & pl.col("DOLocationID").is_in(man))
    seconds = (pl.col("tpep_dropoff_datetime") - pickup).dt.total_seconds()
    clean = manhattan.filter(
        seconds.is_between(60, 7200)
        & pl.col("trip_distance").is_between(0.1, 20.0)
        & (pl.col("fare_amount") > 0)
        & (pl.col("total_amount") > 0)
        & (pl.col("RatecodeID") == 1)
        & pl.col("passenger_count").is_between(1, 6)
        & (pl.col("mta_tax") == 0.5)
        & (pl.col("improvement_surcharge") == 0.3)
        & pl.col("congestion_surcharge").is_in([2.5])
        & pickup.dt.date().is_between(dt.date(2019, 12, 1), dt.date(2019, 12, 31))
    ).drop_nulls(["VendorID", "passenger_count", "RatecodeID", "payment_type", "trip_distance",
                  "fare_amount", "total_amount"])
    before = clean.filter(pickup < dt.datetime(2019, 12, 22))
    weekdays = before.filter(pickup.dt.weekday() <= 5)  # polars: Monday = 1
    return {"raw": raw, "window": window, "manhattan": manhattan, "clean": clean,
            "before_holiday": before, "weekdays": weekdays}


def counts(steps: dict[str, pl.LazyFrame]) -> list[int]:
    return [steps[k].select(pl.len()).collect().item() for k in ("raw", "window", "manhattan", "clean",
                                                                  "before_holiday")]


# -------------------------------------------------------------------------- the trips
def test_trips_schema_matches_tlc_2019(city):
    f = pq.ParquetFile(city[0] / "trips.parquet")
    assert [(x.name, x.type) for x in f.schema_arrow] == TLC_COLUMNS
    assert f.metadata.num_rows == ROWS
    assert 1 <= f.metadata.num_row_groups <= 2  # row groups of about a million rows
    t = pl.read_parquet(city[0] / "trips.parquet")
    assert t["airport_fee"].null_count() == ROWS
    assert set(t["store_and_fwd_flag"].drop_nulls().unique()) == {"N", "Y"}
    # TLC timestamps have one-second resolution.
    us = t["tpep_pickup_datetime"].dt.epoch("us")
    assert (us % 1_000_000 == 0).all()
    # Missing values come together, as in TLC files, and nowhere else.
    nulls = t.select(pl.col(c).is_null() for c in ("VendorID", "passenger_count", "RatecodeID",
                                                   "store_and_fwd_flag", "payment_type"))
    assert nulls.n_unique() == 2 and nulls.to_numpy().any(axis=1).sum() == nulls.to_numpy().all(axis=1).sum()
    others = [c for c, _ in TLC_COLUMNS if c not in nulls.columns and c != "airport_fee"]
    assert t.select(others).null_count().sum_horizontal().item() == 0
    # Rows are roughly in pickup order (days in order; strays dated outside the month aside).
    day = t["tpep_pickup_datetime"].dt.date()
    inside = day.is_between(dt.date(2019, 12, 1), dt.date(2019, 12, 31))
    assert day.filter(inside).is_sorted()


def test_clean_rows_are_plausible_trips(city):
    steps = funnel(city[0] / "trips.parquet", city[0] / "taxi_zone_lookup.csv")
    t = steps["weekdays"].with_columns(
        ((pl.col("tpep_dropoff_datetime") - pl.col("tpep_pickup_datetime")).dt.total_seconds()).alias("s")
    ).collect()
    speed = t["trip_distance"] / (t["s"] / 3600)
    assert 6 < speed.median() < 10  # Manhattan morning traffic
    assert 1.2 < t["trip_distance"].mean() < 2.8
    parts = ["fare_amount", "extra", "mta_tax", "tip_amount", "tolls_amount", "improvement_surcharge",
             "congestion_surcharge"]
    total = t.select(pl.sum_horizontal(parts)).to_series()
    assert (total - t["total_amount"]).abs().max() < 0.011
    assert ((t["fare_amount"] * 2) % 1 == 0).all()  # the meter counts in 50 cents
    assert (t.filter(pl.col("payment_type") == 2)["tip_amount"] == 0).all()  # cash: no recorded tip
    assert t.filter(pl.col("payment_type") == 1)["tip_amount"].mean() > 1.0
    assert 0.01 < (t["PULocationID"] == t["DOLocationID"]).mean() < 0.08  # some trips within a zone


def test_consistency_funnel_and_demand_table_are_exact_at_400k_rows(city):
    """Consistency check: the generator was tuned to this (category sizes of the paper's funnel
    and demand table), here counted with the independent polars re-implementation of the rules."""
    steps = funnel(city[0] / "trips.parquet", city[0] / "taxi_zone_lookup.csv")
    assert counts(steps) == [ROWS, *PAPER_FUNNEL[1:]]
    assert city[1]["expected_funnel"]["window"] == PAPER_FUNNEL[1]
    by_zone = dict(steps["weekdays"].group_by("PULocationID").len().collect().iter_rows())
    demand = paper_demand()
    assert {z: by_zone.get(z) for z in demand} == demand
    others = {z: n for z, n in by_zone.items() if z not in demand}
    assert set(others) <= set(MANHATTAN) and max(others.values()) < min(demand.values())
    top = sorted(by_zone, key=by_zone.get, reverse=True)[:20]
    assert sorted(top) == sorted(paper_top20())


def test_consistency_top20_arrival_rate_is_the_published_one(city):
    """lambda_ij = N_ij / (15 * 3600 s) over distinct top-20 pairs: the authors' published rates,
    46,682.7 expected arrivals per 10 hours (the paper's episode drew 46,377).

    Consistency check: the generator was built to this (the published counts, and no trips on
    the 32 unpublished pairs among the 20)."""
    steps = funnel(city[0] / "trips.parquet", city[0] / "taxi_zone_lookup.csv")
    top = paper_top20()
    n = (
        steps["weekdays"]
        .filter(pl.col("PULocationID").is_in(top) & pl.col("DOLocationID").is_in(top)
                & (pl.col("PULocationID") != pl.col("DOLocationID")))
        .select(pl.len()).collect().item()
    )
    days = steps["weekdays"].select(pl.col("tpep_pickup_datetime").dt.date().n_unique()).collect().item()
    assert days == 15
    published = published_trips().loc[top, top].to_numpy()
    np.fill_diagonal(published, np.nan)
    assert n == np.nansum(published) == 70_024
    assert n / (days * 3600) * 36_000 == pytest.approx(46_682.7, abs=0.05)
    assert city[1]["demand"]["top20_trips"] == n


def test_consistency_published_pairs_are_exact_at_400k_rows(city):
    """Clean weekday window trips per pair of the 63 zones: exactly the authors' N_ij on each of
    the 1,585 published pairs (diagonal included), at most 14 on the others.

    Consistency check: the generator was built to this (the published counts, :mod:`.demand`)."""
    steps = funnel(city[0] / "trips.parquet", city[0] / "taxi_zone_lookup.csv")
    pairs = steps["weekdays"].group_by("PULocationID", "DOLocationID").len().collect()
    published = published_trips()
    ids = published.index.tolist()
    got = (pairs.to_pandas().pivot(index="PULocationID", columns="DOLocationID", values="len")
           .reindex(index=ids, columns=ids).fillna(0).to_numpy())
    mask = published.notna().to_numpy()
    assert mask.sum() == 1_585
    np.testing.assert_array_equal(got[mask], published.to_numpy()[mask])
    assert got[~mask].max() <= 14
    assert city[1]["demand"]["published_pairs_exact"] == 1_585
    assert city[1]["demand"]["max_unpublished_pair_trips"] == got[~mask].max()


def test_consistency_congestion_reading_changes_the_pass_rate_like_real_files(city):
    """Consistency check: the generator was tuned to this (the shares of DIRT_MIX give the
    paper's 93% pass rate, and about 96% when a congestion surcharge of 0.00 is allowed)."""
    steps = funnel(city[0] / "trips.parquet", city[0] / "taxi_zone_lookup.csv")
    manhattan = steps["manhattan"].select(pl.len()).collect().item()
    zero = steps["manhattan"].filter(pl.col("congestion_surcharge") == 0.0).select(pl.len()).collect().item()
    assert PAPER_FUNNEL[3] / manhattan == pytest.approx(0.932, abs=0.002)
    assert 0.95 < (PAPER_FUNNEL[3] + zero) / manhattan < 0.97  # real 2019 samples: about 95.5%


def test_dirt_is_of_every_documented_kind(city):
    t = pl.read_parquet(city[0] / "trips.parquet")
    s = (t["tpep_dropoff_datetime"] - t["tpep_pickup_datetime"]).dt.total_seconds()
    checks = {
        "nulls": t["VendorID"].is_null(),
        "passengers 0": t["passenger_count"] == 0,
        "distance 0": t["trip_distance"] == 0,
        "negative distance": t["trip_distance"] < 0,
        "distance > 20": t["trip_distance"] > 20,
        "fare <= 0": t["fare_amount"] <= 0,
        "total <= 0": t["total_amount"] <= 0,
        "ratecode 99": t["RatecodeID"] == 99,
        "ratecode 5": t["RatecodeID"] == 5,
        "mta tax": t["mta_tax"] != 0.5,
        "improvement": t["improvement_surcharge"] != 0.3,
        "congestion 0": t["congestion_surcharge"] == 0.0,
        "under a minute": s < 60,
        "dropoff before pickup": s < 0,
        "over two hours": s > 7200,
        "zone 264": t["PULocationID"] == 264,
        "zone 265": t["DOLocationID"] == 265,
        "2019-11-30": t["tpep_pickup_datetime"].dt.date() == dt.date(2019, 11, 30),
        "2020-01-01": t["tpep_pickup_datetime"].dt.date() == dt.date(2020, 1, 1),
        "2008-12-31": t["tpep_pickup_datetime"].dt.date() == dt.date(2008, 12, 31),
    }
    missing = [k for k, v in checks.items() if not v.fill_null(False).any()]
    assert missing == []


def test_consistency_zone_236_has_long_gaps_on_20_december_only(city):
    """Consistency check: the generator was built to show this (two lulls of zone 236 on 20
    December, the paper's observation; mildly ramped uniform pickup seconds elsewhere)."""
    steps = funnel(city[0] / "trips.parquet", city[0] / "taxi_zone_lookup.csv")
    t = steps["weekdays"].filter(pl.col("PULocationID") == 236).select(
        pl.col("tpep_pickup_datetime").dt.date().alias("day"), pl.col("tpep_pickup_datetime").dt.epoch("s").alias("t")
    ).collect()
    gaps = {d: np.diff(np.sort(g["t"].to_numpy())) for (d,), g in t.group_by("day")}
    assert gaps[dt.date(2019, 12, 20)].max() >= 200
    assert max(g.max() for d, g in gaps.items() if d != dt.date(2019, 12, 20)) < 120
    x = np.concatenate([g for d, g in gaps.items() if d != dt.date(2019, 12, 20)])
    assert 0.9 < x.std() / x.mean() < 1.15  # exponential-like interarrivals (CV about 1)
    assert 0.05 < (x == 0).mean() < 0.25  # ties: one-second timestamps at ~15 pickups a minute


# ------------------------------------------------------- the day outside 8-9 AM
PROFILE_CSV = REPO / "pipeline" / "samplecity" / "hourly_profile.csv"
SHARES = [f"share_h{h:02d}" for h in range(24)]
#: p-value below which a chi-square test fails: the draws are of a fixed seed, so a correct
#: generator fails it with probability 0.1% over seeds, and never from one run to the next.
CHI2_ALPHA = 1e-3
#: Expected counts per chi-square cell at least this (Cochran's rule); adjacent hours are merged.
CHI2_MIN_EXPECTED = 5.0


def hourly_profile() -> pd.DataFrame:
    return pd.read_csv(PROFILE_CSV, comment="#").set_index("LocationID")


def outside_window_weekday_hours(trips: Path) -> pd.DataFrame:
    """Out-of-window pickups of the month's weekdays (Christmas aside) from Manhattan: zone x hour counts.

    Every row with a pickup outside 8-9 AM is of category C (window rows' dirt moves dates, never hours)."""
    pickup = pl.col("tpep_pickup_datetime")
    t = (pl.scan_parquet(trips)
         .filter((pickup.dt.hour() != 8) & (pickup.dt.weekday() <= 5)
                 & pickup.dt.date().is_between(dt.date(2019, 12, 1), dt.date(2019, 12, 31)) & (pickup.dt.date() != dt.date(2019, 12, 25))
                 & pl.col("PULocationID").is_in(MANHATTAN))
         .group_by("PULocationID", pickup.dt.hour().alias("hour")).len().collect().to_pandas())
    return t.pivot(index="PULocationID", columns="hour", values="len").reindex(columns=range(24)).fillna(0)


def merged_cells(observed: np.ndarray, expected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Adjacent cells merged until each expects at least :data:`CHI2_MIN_EXPECTED` (by the
    expectations only, so the test stays a chi-square test); a short last cell joins the one before."""
    obs, exp, o, e = [], [], 0.0, 0.0
    for oi, ei in zip(observed, expected):
        o, e = o + oi, e + ei
        if e >= CHI2_MIN_EXPECTED:
            obs.append(o), exp.append(e)
            o = e = 0.0
    if e > 0:
        obs[-1], exp[-1] = obs[-1] + o, exp[-1] + e
    return np.array(obs), np.array(exp)


def test_hourly_profile_covers_every_manhattan_zone_and_sums_to_one():
    from pipeline.samplecity.measure_profile import MIN_TRIPS

    p = hourly_profile()
    assert sorted(p.index) == MANHATTAN and list(p.columns) == ["source", "trips", *SHARES]
    shares = p[SHARES].to_numpy()
    np.testing.assert_allclose(shares.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert (shares >= 0).all() and (p["share_h08"] > 0).all()  # the hour-8 share scales each zone's day
    assert set(p["source"]) <= {"zone", "group", "borough"}
    assert (p.loc[p["source"] == "zone", "trips"] >= MIN_TRIPS).all()
    assert (p.loc[p["source"] != "zone", "trips"] < MIN_TRIPS).all()
    # The zones of one fallback group share one profile: at most two (Yellow Zone, Boro Zone) and Manhattan's.
    assert len(p.loc[p["source"] != "zone", SHARES].drop_duplicates()) <= 3
    head = [line for line in PROFILE_CSV.read_text().splitlines() if line.startswith("#")]
    assert any("yellow_tripdata_sample_2019-01.csv" in line for line in head)
    assert any(f"at least {MIN_TRIPS} trips" in line for line in head)


def test_consistency_outside_window_weekday_hours_follow_each_zones_profile(city):
    """Per Manhattan zone, the hours of its weekday out-of-window pickups against the committed
    profile (hours other than 8, renormalised): one chi-square over all zones, adjacent hours merged
    to expected counts of 5.

    Consistency check: the generator was built to this (it draws the hours from that profile)."""
    got = outside_window_weekday_hours(city[0] / "trips.parquet")
    p = hourly_profile().loc[got.index, SHARES].to_numpy()
    p[:, 8] = 0.0
    stat = df = 0.0
    for observed, shares in zip(got.to_numpy(), p):
        if observed.sum() < 2 * CHI2_MIN_EXPECTED:  # too few for two cells
            continue
        o, e = merged_cells(observed, observed.sum() * shares / shares.sum())
        stat += ((o - e) ** 2 / e).sum()
        df += len(o) - 1
    assert got.to_numpy().sum() > 50_000 and df > 500
    assert stats.chi2.sf(stat, df) > CHI2_ALPHA, (stat, df)


def test_consistency_a_zones_day_is_its_morning_times_the_profile(city):
    """Per zone of the paper's table, its share of the weekday out-of-window pickups against its
    calibrated morning m_z times (1 - share[8]) / share[8] (the whole day the profile implies for
    it, hour 8 aside): a chi-square over the zones, given their total.

    Consistency check: the generator was built to this (each zone's day is scaled from its morning)."""
    got = outside_window_weekday_hours(city[0] / "trips.parquet").sum(axis=1)
    demand = paper_demand()
    p = hourly_profile()
    zones = sorted(demand)
    day = np.array([demand[z] * (1 - p.loc[z, "share_h08"]) / p.loc[z, "share_h08"] for z in zones])
    observed = got.reindex(zones).fillna(0).to_numpy()
    expected = observed.sum() * day / day.sum()
    assert expected.min() > 50
    stat = ((observed - expected) ** 2 / expected).sum()
    assert stats.chi2.sf(stat, len(zones) - 1) > CHI2_ALPHA, stat


@requires_real
@pytest.mark.realdata
def test_measuring_the_real_samples_reproduces_the_committed_profile(tmp_path):
    from pipeline.samplecity.measure_profile import main

    out = tmp_path / "hourly_profile.csv"
    main(["--real", str(REAL_DIR), "--out", str(out)])
    assert out.read_bytes() == PROFILE_CSV.read_bytes()


# --------------------------------------------------------------------- determinism
def test_same_arguments_give_identical_files(city, tmp_path):
    again = generate(tmp_path, rows=ROWS, seed=0)
    assert again == city[1]
    for name in FILES:
        assert sha(tmp_path / name) == sha(city[0] / name), name


def test_the_window_does_not_depend_on_the_out_of_window_rows(city, tmp_path):
    generate(tmp_path, rows=category_sizes(ROWS).window, seed=0)
    window = [pl.read_parquet(d / "trips.parquet").filter(pl.col("tpep_pickup_datetime").dt.hour() == 8)
              for d in (city[0], tmp_path)]
    assert window[0].height == PAPER_FUNNEL[1]
    assert window[0].equals(window[1])


def test_another_seed_gives_another_month(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    generate(a, rows=30_000, seed=1)
    generate(b, rows=30_000, seed=2)
    assert sha(a / "trips.parquet") != sha(b / "trips.parquet")
    assert sha(a / "taxi_zone_lookup.csv") == sha(b / "taxi_zone_lookup.csv")
    assert counts(funnel(a / "trips.parquet", a / "taxi_zone_lookup.csv")) == \
        counts(funnel(b / "trips.parquet", b / "taxi_zone_lookup.csv"))


# ------------------------------------------------------------------- row categories
def test_consistency_category_sizes_hit_the_paper_funnel():
    """Consistency check: the generator was tuned to this (category sizes from the paper's funnel
    and demand table); the scaling of smaller months is checked too."""
    full = category_sizes(6_896_317)
    f = full.funnel()
    assert [f[k] for k in ("raw", "window", "manhattan", "clean", "before_holiday")] == PAPER_FUNNEL
    assert f["weekdays"] == sum(full.table.values())
    assert {z: full.table[z] for z in paper_demand()} == paper_demand()
    assert sum(full.dirty.values()) == PAPER_FUNNEL[2] - PAPER_FUNNEL[3]
    # Fewer rows shrink only the out-of-window category while the window fits ...
    small = category_sizes(300_000)
    assert small.window == full.window and small.outside_window == 300_000 - full.window
    assert category_sizes(full.window).outside_window == 0


def test_below_the_window_every_category_scales(tmp_path):
    rows = 40_000
    cats = category_sizes(rows)
    assert cats.rows == rows and cats.outside_window == 0
    generate(tmp_path, rows=rows, seed=0)
    got = counts(funnel(tmp_path / "trips.parquet", tmp_path / "taxi_zone_lookup.csv"))
    assert got[:2] == [rows, rows]
    for k in (2, 3, 4):  # the funnel's ratios survive the scaling
        assert got[k] / got[1] == pytest.approx(PAPER_FUNNEL[k] / PAPER_FUNNEL[1], rel=0.002)
    scale = rows / PAPER_FUNNEL[1]
    assert all(abs(cats.table[z] - n * scale) <= 1 for z, n in paper_demand().items())


@pytest.mark.parametrize("kwargs, match", [
    # Any month from February 2009 (the first TLC yellow-trip files of this layout) has a calendar.
    ({"rows": 400_000, "seed": 0, "year": 2009, "month": 1}, "data.source=tlc"),
    ({"rows": 400_000, "seed": 0, "month": 13}, "2009-02"),
    ({"rows": 9_999, "seed": 0}, "data.sample_rows"),
    ({"rows": 4e5, "seed": 0}, "data.sample_rows"),
    ({"rows": 400_000, "seed": -1}, "seed"),
])
def test_bad_arguments_are_pipeline_errors(tmp_path, kwargs, match):
    with pytest.raises(UserError, match=match):
        generate(tmp_path, **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_missing_output_directory_is_an_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        generate(tmp_path / "nope", rows=400_000, seed=0)


# -------------------------------------------------------------------------- the zones
def test_zone_file_has_the_tlc_columns_and_quirks(city, zones):
    assert zones.crs.to_epsg() == 2263
    assert list(zones.columns) == ["OBJECTID", "Shape_Leng", "Shape_Area", "zone", "LocationID", "borough",
                                   "geometry"]
    assert len(zones) == 263 and zones["OBJECTID"].tolist() == list(range(1, 264))
    loc = zones["LocationID"].tolist()
    assert loc.count(56) == 2 and loc.count(103) == 3
    assert zones.loc[zones["LocationID"] == 103, "OBJECTID"].tolist() == [103, 104, 105]
    assert not {57, 104, 105} & set(loc) and set(loc) == set(range(1, 264)) - {57, 104, 105}
    assert zones.geometry.is_valid.all()
    assert zones["borough"].value_counts().to_dict() == {"Queens": 69, "Manhattan": 69, "Brooklyn": 61,
                                                           "Bronx": 43, "Staten Island": 20, "EWR": 1}
    # Shape_Leng/Shape_Area are in degrees, as in the TLC file.
    assert zones["Shape_Area"].max() < 0.01 and zones["Shape_Leng"].max() < 1.0


def test_zone_zip_and_dbf_are_reproducible_by_construction(city):
    with zipfile.ZipFile(city[0] / "taxi_zones.zip") as zf:
        names = zf.namelist()
        assert names == sorted(names) == ["taxi_zones.dbf", "taxi_zones.prj", "taxi_zones.shp",
                                          "taxi_zones.shx"]
        assert {i.date_time for i in zf.infolist()} == {(2019, 12, 1, 0, 0, 0)}
        dbf = zf.read("taxi_zones.dbf")
    assert tuple(dbf[1:4]) == (119, 12, 1)  # dBASE last-update date: 2019-12-01


def test_manhattan_has_a_64_zone_component_and_three_isolated_zones(zones):
    import shapely
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    man = zones[zones["borough"] == "Manhattan"].dissolve("LocationID")
    geoms, ids = man.geometry.values, man.index.tolist()
    touches = np.array([[i != j and geoms[i].touches(geoms[j]) for j in range(len(ids))] for i in range(len(ids))])
    intersects = np.array([[i != j and geoms[i].intersects(geoms[j]) for j in range(len(ids))]
                           for i in range(len(ids))])
    np.testing.assert_array_equal(touches, intersects)  # shared edges, no overlaps
    _, label = connected_components(csr_matrix(touches))
    sizes = np.bincount(label)
    assert sorted(sizes.tolist(), reverse=True) == [64, 1, 1, 1]
    alone = sorted(ids[k] for k in range(len(ids)) if sizes[label[k]] == 1)
    assert alone == [103, 153, 202]
    # Isolated zones touch nothing at all, not even with 100 ft of slack.
    others = zones[~zones["LocationID"].isin([103, 153, 202])].geometry
    for z in alone:
        assert not others.intersects(man.geometry.loc[z].buffer(100)).any()
    # The island touches no other borough.
    island = shapely.union_all(man.geometry.drop([103, 153, 202]).values)
    assert island.geom_type == "Polygon"
    assert not zones[zones["borough"] != "Manhattan"].intersects(island).any()


def test_consistency_sample_centroids_reproduce_the_paper_distance_table(city, zones):
    """Centroids as the pipeline computes them (EPSG:2263, then lat/lon) give back the table.

    Consistency check: the generator was tuned to this (the 20 centroids are pinned on the
    positions recovered from the paper's table)."""
    ids = paper_top20()
    D = pd.read_csv(PAPER_DIR / "distance_miles_20_zones.csv", index_col=0).to_numpy()
    cent = zones.dissolve("LocationID").geometry.centroid.to_crs("EPSG:4326")
    lat = np.array([cent.loc[z].y for z in ids])
    lon = np.array([cent.loc[z].x for z in ids])
    assert np.abs(geo.paper_distance_miles(lat, lon) - D).max() <= 0.01
    rec = geo.recover_paper_positions(D, ids)
    assert geo.haversine_miles(lat, lon, rec.lat, rec.lon).max() * 5280 < 1.0  # feet
    assert city[1]["geometry"]["sample_table_residual_mi"] <= 0.01


# ------------------------------------------------------------------------- the lookup
def test_lookup_is_in_tlc_format(city, lookup):
    raw = (city[0] / "taxi_zone_lookup.csv").read_bytes()
    lines = raw.split(b"\r\n")
    assert lines[0] == b'"LocationID","Borough","Zone","service_zone"'
    assert lines[-1] == b"" and len(lines) == 267 and b"\n" not in raw.replace(b"\r\n", b"")
    assert lines[1].startswith(b'1,"EWR","')
    assert lookup["LocationID"].tolist() == list(range(1, 266))
    assert sorted(lookup.loc[lookup["Borough"] == "Manhattan", "LocationID"]) == MANHATTAN
    assert lookup.set_index("LocationID").loc[[264, 265], "Borough"].tolist() == ["Unknown", "Unknown"]
    b = lookup.set_index("LocationID")["Borough"]
    assert b[1] == "EWR" and b[132] == "Queens" and b[138] == "Queens"
    assert lookup["service_zone"].value_counts().to_dict() == {"Boro Zone": 205, "Yellow Zone": 55,
                                                               "Airports": 2, "N/A": 2, "EWR": 1}


def test_lookup_and_zone_file_agree(zones, lookup):
    b = lookup.set_index("LocationID")["Borough"]
    assert (zones["borough"].to_numpy() == b.loc[zones["LocationID"]].to_numpy()).all()
    z = lookup.set_index("LocationID")["Zone"]
    assert (zones["zone"].to_numpy() == z.loc[zones["LocationID"]].to_numpy()).all()


# ------------------------------------------------------------------------ real data
@requires_real
@pytest.mark.realdata
def test_formats_match_the_real_tlc_files(city, zones):
    import geopandas as gpd

    real_lookup = (REAL_DIR / "taxi+_zone_lookup.csv").read_bytes()
    ours = (city[0] / "taxi_zone_lookup.csv").read_bytes()
    assert ours.split(b"\r\n")[0] == real_lookup.split(b"\r\n")[0]
    assert ours.count(b"\r\n") == real_lookup.count(b"\r\n")
    real = pd.read_csv(REAL_DIR / "taxi+_zone_lookup.csv")
    mine = pd.read_csv(city[0] / "taxi_zone_lookup.csv")
    assert (real["Borough"] == "Manhattan").tolist() == (mine["Borough"] == "Manhattan").tolist()
    assert real.dtypes.to_dict() == mine.dtypes.to_dict()
    shp = gpd.read_file(REAL_DIR / "taxi_zones" / "taxi_zones.shp")
    assert list(shp.columns) == list(zones.columns)
    assert shp.dtypes.astype(str).to_dict() == zones.dtypes.astype(str).to_dict()
    assert shp["LocationID"].tolist() == zones["LocationID"].tolist()
    assert shp.crs.to_epsg() == zones.crs.to_epsg()
    # The first 18 columns of the seaborn copy carry the original TLC 2019 names, in order.
    header = (REAL_DIR / "seaborn" / "raw_taxis.csv").read_text().splitlines()[0].split(",")[:18]
    assert header == [c for c, _ in TLC_COLUMNS[:18]]


# --------------------------------------------------------------------- the full month
@pytest.mark.slow
def test_consistency_full_month_reproduces_the_paper_funnel(tmp_path):
    """The default month, through the project's own clean stage: the paper's funnel at every step.

    Consistency check: the generator was tuned to this (category sizes of the paper's funnel)."""
    from pipeline.clean import run

    facts = generate(tmp_path, rows=6_896_317, seed=0)
    _, got, _ = run(P.section("clean"), "Manhattan", tmp_path / "trips.parquet",
                    tmp_path / "taxi_zone_lookup.csv", 2019, 12)
    assert [s["rows"] for s in got["steps"][:5]] == PAPER_FUNNEL
    assert facts["expected_funnel"]["raw"] == PAPER_FUNNEL[0]
    assert facts["demand"]["expected_arrivals_10h"] == pytest.approx(46_682.7, abs=0.05)
    assert facts["demand"]["published_pairs_exact"] == 1_585
