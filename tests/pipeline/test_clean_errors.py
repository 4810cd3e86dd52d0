"""Clean stage on input it cannot use.

A step that removes every row is a one-line error naming the step's parameter (for
``clean``, the rule and the values it expected and found), and the funnel is still
written: it is the diagnosis. A trips file whose columns repeat, or repeat up to
case, is an error naming both columns. Messages name the user's file (by the
download manifest), not only the copy in ``data/raw``.
"""

from __future__ import annotations

import datetime as dt
import json

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from common.errors import UserError
from pipeline import clean
from pipeline.clean import EmptyStep, run
from pipeline.tlc import RawLabel, origin_label
from tests import params as P
from tests.helpers import stage_error
from tests.tlcfixtures import trip, trips_frame, write_lookup, write_trips

D = dt.datetime
CLEAN = P.section("clean")
USER_DIR = "/home/me/tlc"  # where the manifest says the user's files are
USER_TRIPS = f"{USER_DIR}/trips.parquet"
STALE = b"the previous run's output"


def manifest(source: str = "local") -> dict:
    """A download manifest for December 2019 whose files came from the user (local) or from TLC (tlc)."""
    key = {"local": "path", "tlc": "url"}[source]
    where = {"local": USER_DIR, "tlc": "https://tlc.example"}[source]
    files = [{"name": name, key: f"{where}/{name}"}
             for name in ("trips.parquet", "taxi_zones.zip", "taxi_zone_lookup.csv")]
    return {"source": source, "year": 2019, "month": 12, "files": files}


@pytest.fixture
def stage_dir(tmp_path, monkeypatch):
    """A directory laid out like the repository for ``pipeline.clean``: params.yaml, data/raw with a manifest,
    and stale outputs of an earlier run; the tests write data/raw/trips.parquet."""
    P.write(tmp_path)
    raw = tmp_path / "data/raw"
    raw.mkdir(parents=True)
    write_lookup(raw / "taxi_zone_lookup.csv")
    (raw / "manifest.json").write_text(json.dumps(manifest()))
    for out in ("data/clean/trips.parquet", "results/clean/funnel.json", "results/clean/daily_counts.csv"):
        (tmp_path / out).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / out).write_bytes(STALE)
    monkeypatch.chdir(tmp_path)
    return tmp_path


# ------------------------------------------------------------- a step left no rows
def test_month_without_the_surcharge_writes_the_funnel_and_names_the_rule(stage_dir, capsys):
    """Like January 2019 (before the congestion surcharge): every row fails clean.congestion_surcharge."""
    rows = [trip(congestion_surcharge=0.0)] * 3 + [trip(congestion_surcharge=None)] * 2
    write_trips(stage_dir / "data/raw/trips.parquet", rows)
    err = stage_error(clean.main, capsys)
    assert err.startswith(f"error: data.local.trips ({USER_TRIPS}, copied to data/raw/trips.parquet): ")
    assert "no rows left after step 'clean' (5 rows entered it)" in err
    assert "every row fails clean.congestion_surcharge (expected congestion_surcharge in [2.5], " \
           "found 0.0 (3 rows), null (2 rows))" in err
    assert "funnel written to results/clean/funnel.json" in err
    funnel = json.loads((stage_dir / "results/clean/funnel.json").read_text())
    assert {s["name"]: s["rows"] for s in funnel["steps"]}["clean"] == 0
    assert {r["name"]: r["failed"] for r in funnel["rules"]}["congestion_surcharge"] == 5
    # Only the funnel is replaced; the other outputs stay as the last run left them, and no temp file is left.
    assert (stage_dir / "data/clean/trips.parquet").read_bytes() == STALE
    assert (stage_dir / "results/clean/daily_counts.csv").read_bytes() == STALE
    assert sorted(p.name for p in (stage_dir / "results/clean").iterdir()) == ["daily_counts.csv",
                                                                               "funnel.json"]


def test_a_clean_month_still_writes_all_three_outputs(stage_dir, capsys):
    write_trips(stage_dir / "data/raw/trips.parquet", [trip()])
    clean.main()
    assert pl.read_parquet(stage_dir / "data/clean/trips.parquet").height == 1
    assert (stage_dir / "results/clean/daily_counts.csv").read_bytes() != STALE
    assert json.loads((stage_dir / "results/clean/funnel.json").read_text())["steps"][-1]["rows"] == 1


def emptied(tmp_path, rows, p=CLEAN) -> EmptyStep:
    trips = write_trips(tmp_path / "t.parquet", rows)
    with pytest.raises(EmptyStep) as ei:
        run(p, "Manhattan", trips, write_lookup(tmp_path / "l.csv"), 2019, 12)
    return ei.value


def test_rules_that_empty_clean_only_together_are_named_by_their_failures(tmp_path):
    exc = emptied(tmp_path, [trip(fare_amount=0.0), trip(fare_amount=0.0), trip(passenger_count=0.0)])
    msg = str(exc)
    assert "no row passes every rule; the most failed: " in msg
    assert "the rule fare_positive (expected fare_amount > 0, found 0.0 (2 rows)) by 2 rows" in msg
    assert "clean.passengers (expected passenger_count in [1, 6], found 0.0 (1 row)) by 1 row" in msg
    assert msg.index("fare_positive") < msg.index("clean.passengers")  # most failures first
    assert exc.funnel["steps"][3] == {"name": "clean", "rows": 0}


@pytest.mark.parametrize("rows, p, step, names", [
    ([trip(tpep_pickup_datetime=D(2019, 12, 2, 10, 0), tpep_dropoff_datetime=D(2019, 12, 2, 10, 15))], CLEAN,
     "window", "no pickup time of day in the span ['08:00', '09:00'] of demand.bins"),
    ([trip(PULocationID=132)], CLEAN, "manhattan", "borough 'Manhattan' (param borough"),
    ([trip()], P.section("clean", holiday_cutoff="2019-12-01"), "before_holiday",
     "clean.holiday_cutoff 2019-12-01"),
    ([trip()], P.section("clean", weekdays=[5, 6]), "weekdays", "clean.weekdays [5, 6]"),
    ([trip(tpep_pickup_datetime=D(2019, 11, 4, 8, 15), tpep_dropoff_datetime=D(2019, 11, 4, 8, 30))], CLEAN,
     "clean", ("every row fails data.year/data.month (expected tpep_pickup_datetime in 2019-12, "
               "found 2019-11")),
])
def test_each_emptied_step_names_its_parameter(tmp_path, rows, p, step, names):
    msg = str(emptied(tmp_path, rows, p))
    assert f"no rows left after step '{step}'" in msg and names in msg, msg


# ---------------------------------------------------- columns repeated in the trips file
def test_column_duplicated_by_case_is_an_error_naming_both(tmp_path):
    df = trips_frame([trip(RatecodeID=5.0)]).with_columns(pl.lit(1.0).alias("ratecodeid"))
    df.write_parquet(tmp_path / "t.parquet")
    with pytest.raises(UserError) as ei:
        run(CLEAN, "Manhattan", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)
    msg = str(ei.value)
    assert msg.startswith(f"{tmp_path / 't.parquet'}: columns RatecodeID and ratecodeid differ only in case")
    assert "\n" not in msg


def test_exact_duplicate_column_is_an_error_not_a_traceback(tmp_path):
    table = trips_frame([trip()]).to_arrow()
    table = table.append_column("fare_amount", pa.array([1.0]))
    pq.write_table(table, tmp_path / "t.parquet")
    with pytest.raises(UserError, match=r"t\.parquet: column fare_amount appears 2 times"):
        run(CLEAN, "Manhattan", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)


def test_unused_column_duplicated_by_case_is_harmless(tmp_path):
    """TLC files carry airport_fee or Airport_fee; the pipeline does not use it, so both may be there."""
    df = trips_frame([trip()]).with_columns(pl.lit(0.0).alias("Airport_fee"))
    df.write_parquet(tmp_path / "t.parquet")
    kept, _, _ = run(CLEAN, "Manhattan", tmp_path / "t.parquet", write_lookup(tmp_path / "l.csv"), 2019, 12)
    assert kept.height == 1


def test_duplicated_column_in_the_stage_names_the_users_file(stage_dir, capsys):
    df = trips_frame([trip()]).with_columns(pl.lit(1.0).alias("ratecodeid"))
    df.write_parquet(stage_dir / "data/raw/trips.parquet")
    err = stage_error(clean.main, capsys)
    assert err.startswith(f"error: data.local.trips ({USER_TRIPS}, copied to data/raw/trips.parquet): "
                          "columns RatecodeID and ratecodeid differ only in case")
    # Not an empty step: the stage writes nothing.
    assert (stage_dir / "results/clean/funnel.json").read_bytes() == STALE


# ---------------------------------------------------------- naming the user's files
def test_origin_label_by_source():
    assert origin_label("data/raw/trips.parquet", manifest("tlc")) == \
        "data.urls.trips (https://tlc.example/trips.parquet, downloaded to data/raw/trips.parquet)"
    local = manifest()
    assert origin_label("data/raw/taxi_zones.zip", local) == \
        f"data.local.zones ({USER_DIR}/taxi_zones.zip, copied to data/raw/taxi_zones.zip)"
    local["files"][1]["members"] = ["taxi_zones.shp", "taxi_zones.shx", "taxi_zones.dbf"]
    assert origin_label("data/raw/taxi_zones.zip", local).endswith(", zipped into data/raw/taxi_zones.zip)")
    sample = {"source": "sample", "files": [{"name": "trips.parquet", "generator": "pipeline.samplecity"}]}
    assert origin_label("data/raw/trips.parquet", sample) == "data/raw/trips.parquet"
    for broken in (None, [], {"files": "x"}, {"files": [1]}):
        assert origin_label("data/raw/trips.parquet", broken) == "data/raw/trips.parquet"


def test_raw_label_reads_the_manifest_only_when_formatted(tmp_path):
    label = RawLabel("data/raw/taxi_zone_lookup.csv", tmp_path / "manifest.json")
    assert str(label) == "data/raw/taxi_zone_lookup.csv"  # no manifest: the bare path, no second error
    (tmp_path / "manifest.json").write_text("{not json")
    assert f"{label}" == "data/raw/taxi_zone_lookup.csv"
    (tmp_path / "manifest.json").write_text(json.dumps(manifest("tlc")))
    assert f"{label}: x" == ("data.urls.lookup (https://tlc.example/taxi_zone_lookup.csv, downloaded to "
                             "data/raw/taxi_zone_lookup.csv): x")
