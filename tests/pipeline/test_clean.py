"""Known-answer tests of the cleaning funnel, schema normalisation and bad input."""

from __future__ import annotations

import datetime as dt

import polars as pl
import pytest

from pipeline.clean import STEPS, run
from common.errors import UserError
from pipeline.tlc import scan_trips
from tests import params as P
from tests.realdata import LOOKUP, ge_sample_parquet
from tests.helpers import requires_real
from tests.tlcfixtures import trip, trips_frame, write_lookup, write_trips

D = dt.datetime
CLEAN = P.section("clean")


def funnel_of(tmp_path, rows, p=CLEAN, year=2019, month=12):
    trips = write_trips(tmp_path / "t.parquet", rows)
    lookup = write_lookup(tmp_path / "lookup.csv")
    kept, funnel, daily = run(p, "Manhattan", trips, lookup, year, month)
    return kept, {s["name"]: s["rows"] for s in funnel["steps"]}, funnel, daily


# One row failing each rule, by name; every other field valid.
FAILING = {
    "trip_time_short": trip(tpep_dropoff_datetime=D(2019, 12, 2, 8, 15, 59)),
    "trip_time_long": trip(tpep_dropoff_datetime=D(2019, 12, 2, 10, 15, 1)),
    "distance_zero": trip(trip_distance=0.0),
    "distance_negative": trip(trip_distance=-1.2),
    "distance_long": trip(trip_distance=20.01),
    "fare_zero": trip(fare_amount=0.0),
    "total_negative": trip(total_amount=-3.0),
    "ratecode_jfk": trip(RatecodeID=2.0),
    "ratecode_null": trip(RatecodeID=None),
    "passengers_zero": trip(passenger_count=0.0),
    "passengers_seven": trip(passenger_count=7.0),
    "passengers_null": trip(passenger_count=None),
    "mta_tax": trip(mta_tax=0.0),
    "improvement": trip(improvement_surcharge=0.0),
    "congestion_zero": trip(congestion_surcharge=0.0),
    "congestion_null": trip(congestion_surcharge=None),
    "outside_month": trip(tpep_pickup_datetime=D(2019, 11, 4, 8, 15), tpep_dropoff_datetime=D(2019, 11, 4, 8, 30)),
}


def test_each_rule_removes_its_row_and_boundaries_are_inclusive(tmp_path):
    boundary = [
        trip(tpep_dropoff_datetime=D(2019, 12, 2, 8, 16, 0)),  # exactly 60 s
        trip(tpep_dropoff_datetime=D(2019, 12, 2, 10, 15, 0)),  # exactly 7200 s
        trip(trip_distance=0.1),
        trip(trip_distance=20.0),
        trip(passenger_count=6.0),
    ]
    kept, counts, funnel, _ = funnel_of(tmp_path, boundary + list(FAILING.values()))
    assert counts["manhattan"] == len(boundary) + len(FAILING)
    assert counts["clean"] == len(boundary)
    failed = {r["name"]: r["failed"] for r in funnel["rules"]}
    assert failed["trip_time"] == 2
    assert failed["distance"] == 3
    assert failed["passengers"] == 3
    assert failed["ratecode"] == 2  # JFK rate and a missing rate code
    assert failed["congestion_surcharge"] == 2
    assert failed["in_month"] == 1
    assert kept.height == len(boundary)


def test_funnel_steps_in_order_with_hand_counts(tmp_path):
    rows = [
        trip(),  # kept (Monday)
        trip(tpep_pickup_datetime=D(2019, 12, 2, 9, 0, 0), tpep_dropoff_datetime=D(2019, 12, 2, 9, 10)),  # 09:00 excluded
        trip(tpep_pickup_datetime=D(2019, 12, 2, 7, 59, 59), tpep_dropoff_datetime=D(2019, 12, 2, 8, 10)),
        trip(tpep_pickup_datetime=D(2019, 12, 2, 8, 0, 0), tpep_dropoff_datetime=D(2019, 12, 2, 8, 10)),  # 08:00 kept
        trip(DOLocationID=132),  # to JFK
        trip(PULocationID=264),  # unknown zone
        trip(trip_distance=0.0),  # dirty
        trip(tpep_pickup_datetime=D(2019, 12, 23, 8, 5), tpep_dropoff_datetime=D(2019, 12, 23, 8, 20)),  # holidays
        trip(tpep_pickup_datetime=D(2019, 12, 21, 8, 5), tpep_dropoff_datetime=D(2019, 12, 21, 8, 20)),  # Saturday
        trip(tpep_pickup_datetime=D(2019, 12, 1, 8, 5), tpep_dropoff_datetime=D(2019, 12, 1, 8, 20)),  # Sunday
    ]
    kept, counts, funnel, daily = funnel_of(tmp_path, rows)
    assert [s["name"] for s in funnel["steps"]] == list(STEPS)
    assert counts == {"raw": 10, "window": 8, "manhattan": 6, "clean": 5, "before_holiday": 4, "weekdays": 2}
    assert kept["day_of_week"].to_list() == [0, 0]
    assert kept["trip_time_s"].to_list() == [600, 720]
    assert daily.filter(pl.col("date") == dt.date(2019, 12, 23))["before_holiday"].to_list() == [False]
    assert daily["rows"].sum() == counts["clean"]


def test_congestion_parameter_reading(tmp_path):
    rows = [trip(), trip(congestion_surcharge=0.0)]
    _, counts, _, _ = funnel_of(tmp_path, rows)
    assert counts["clean"] == 1
    _, counts, _, _ = funnel_of(tmp_path, rows, P.section("clean", congestion_surcharge=[0.0, 2.5]))
    assert counts["clean"] == 2


def test_schema_variants_normalise(tmp_path):
    df = trips_frame([trip(), trip(passenger_count=2.0)])
    variant = (
        df.rename({"VendorID": "vendorid", "airport_fee": "Airport_fee", "RatecodeID": "ratecodeid"})
        .with_columns(
            pl.col("passenger_count").cast(pl.Int64),
            pl.col("ratecodeid").cast(pl.Int32),
            pl.col("tpep_pickup_datetime").dt.cast_time_unit("ns"),
            pl.col("tpep_dropoff_datetime").dt.cast_time_unit("ms"),
        )
    )
    variant.write_parquet(tmp_path / "v.parquet")
    out = scan_trips(tmp_path / "v.parquet").collect()
    assert out.schema["tpep_pickup_datetime"] == pl.Datetime("us")
    assert out.schema["passenger_count"] == pl.Float64
    assert out["RatecodeID"].to_list() == [1.0, 1.0]
    # Time-zone-aware UTC timestamps become New York wall-clock time.
    utc = df.with_columns(
        pl.col("tpep_pickup_datetime", "tpep_dropoff_datetime")
        .dt.replace_time_zone("America/New_York").dt.convert_time_zone("UTC")
    )
    utc.write_parquet(tmp_path / "utc.parquet")
    out = scan_trips(tmp_path / "utc.parquet").collect()
    assert out["tpep_pickup_datetime"][0] == D(2019, 12, 2, 8, 15)


@pytest.mark.parametrize(
    "content, message",
    [(b"", "expected a parquet trips file"), (b"<html>Not found</html>", "expected a parquet trips file"),
     (b"PAR1" + b"\0" * 100, "truncated")],
)
def test_bad_files(tmp_path, content, message):
    (tmp_path / "t.parquet").write_bytes(content)
    with pytest.raises(UserError, match=message):
        run(CLEAN, "Manhattan", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)


def test_truncated_real_parquet(tmp_path):
    good = write_trips(tmp_path / "good.parquet", [trip()] * 50)
    data = good.read_bytes()
    (tmp_path / "t.parquet").write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="t.parquet.*truncated"):
        run(CLEAN, "Manhattan", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)


def test_missing_column_is_named(tmp_path):
    trips_frame([trip()]).drop("congestion_surcharge").write_parquet(tmp_path / "t.parquet")
    with pytest.raises(UserError, match="missing required column.*congestion_surcharge"):
        run(CLEAN, "Manhattan", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)


def test_empty_month_and_empty_step(tmp_path):
    trips_frame([]).write_parquet(tmp_path / "t.parquet")
    with pytest.raises(UserError, match="has no rows"):
        run(CLEAN, "Manhattan", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)
    with pytest.raises(UserError, match="no rows left after step 'manhattan'"):
        funnel_of(tmp_path, [trip(PULocationID=132)])
    with pytest.raises(UserError, match="no rows left after step 'clean'"):
        funnel_of(tmp_path, [trip(fare_amount=0.0)])


def test_unknown_borough(tmp_path):
    write_trips(tmp_path / "t.parquet", [trip()])
    with pytest.raises(UserError, match="no zones in borough 'Atlantis'"):
        run(CLEAN, "Atlantis", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)


def test_lookup_without_borough_column(tmp_path):
    write_trips(tmp_path / "t.parquet", [trip()])
    (tmp_path / "l.csv").write_text("LocationID,Zone\n1,x\n")
    with pytest.raises(UserError, match="lacks column.*Borough"):
        run(CLEAN, "Manhattan", tmp_path / "t.parquet", tmp_path / "l.csv", 2019, 12)


@requires_real
def test_real_2019_samples_pass_rate(tmp_path):
    """On ten real monthly samples of 2019 the appendix's reading passes about 92% (paper: 93%)."""
    entered = passed = 0
    for month in range(2, 12):
        path = ge_sample_parquet(tmp_path / f"{month}.parquet", month)
        p = P.section("clean", holiday_cutoff="2020-01-01")
        _, funnel, _ = run(p, "Manhattan", path, LOOKUP, 2019, month)
        steps = {s["name"]: s["rows"] for s in funnel["steps"]}
        entered += steps["manhattan"]
        passed += steps["clean"]
    assert entered > 3500
    assert 0.90 < passed / entered < 0.95
