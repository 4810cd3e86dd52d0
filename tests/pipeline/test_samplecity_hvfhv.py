"""The sample city's High Volume FHV edition (pipeline/samplecity/hvfhv.py): deterministic, in the 24-column
layout the reader recognises, its requests the yellow sample month's pickups, its waits positive with the
documented medians, and the pipeline's download and clean stages taking it offline."""

from __future__ import annotations

import datetime as dt
import hashlib
import json

import numpy as np
import polars as pl
import pytest

from common.errors import UserError
from pipeline import clean, download
from pipeline.fhvhv import COLUMNS, LAYOUT_24, header, scan_fhvhv
from pipeline.samplecity import generate, generate_months, hvfhv
from pipeline.schema import DemandParams, DownloadView
from tests import params as P
from tests.helpers import REPO

ROWS = 30_000  # below the paper's window: every category at about a tenth, a few seconds to generate
REQUEST = DemandParams(bins=[["08:00", "09:00"]], arrival_time="request")


def sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    out = tmp_path_factory.mktemp("hvfhv")
    facts = generate(out, rows=ROWS, seed=0, service="fhvhv")
    return out, facts, pl.read_parquet(out / "trips.parquet")


def test_the_same_seed_gives_the_same_bytes_and_another_seed_another_month(city, tmp_path):
    again, other = tmp_path / "again", tmp_path / "other"
    again.mkdir(), other.mkdir()
    assert generate(again, rows=ROWS, seed=0, service="fhvhv") == city[1]
    for name in ("trips.parquet", "taxi_zones.zip", "taxi_zone_lookup.csv"):
        assert sha(again / name) == sha(city[0] / name), name
    generate(other, rows=ROWS, seed=1, service="fhvhv")
    assert sha(other / "trips.parquet") != sha(city[0] / "trips.parquet")


def test_it_is_the_24_column_layout_the_reader_recognises(city):
    out, facts, t = city
    assert t.columns == list(COLUMNS[LAYOUT_24]) and t.height == ROWS
    assert header(out / "trips.parquet") == LAYOUT_24
    frame = scan_fhvhv(out / "trips.parquet").frame.collect()
    assert frame.height == ROWS and frame["request"].null_count() == 0
    assert facts["service"] == "fhvhv" and facts["layout"] == LAYOUT_24 and facts["edition_version"] == hvfhv.VERSION
    assert "expected_funnel" not in facts  # the yellow rules' funnel: not this service's
    # TLC timestamps are whole seconds; the file is in request order day by day
    assert (t["request_datetime"].dt.epoch("us") % 1_000_000 == 0).all()
    day = t["request_datetime"].dt.date()
    assert day.filter(day.is_between(dt.date(2019, 12, 1), dt.date(2019, 12, 31))).is_sorted()


def test_the_requests_are_the_yellow_sample_months_pickups(city, tmp_path):
    """The same rows and seed: the yellow month's pickups, places and trip times, row by row."""
    generate(tmp_path, rows=ROWS, seed=0)
    y = pl.read_parquet(tmp_path / "trips.parquet")
    t = city[2]
    assert t["request_datetime"].to_list() == y["tpep_pickup_datetime"].to_list()
    assert (t["PULocationID"] == y["PULocationID"]).all() and (t["DOLocationID"] == y["DOLocationID"]).all()
    seconds = (y["tpep_dropoff_datetime"] - y["tpep_pickup_datetime"]).dt.total_seconds()
    assert (t["trip_time"] == seconds.clip(lower_bound=0)).all()
    assert (t["trip_miles"] == y["trip_distance"].clip(lower_bound=0.0)).all()


def test_the_waits_are_positive_with_the_documented_medians(city):
    """on_scene - request: a lognormal per zone whose median is the manifest's (a known answer: 240 s at the
    median Manhattan zone's demand, shorter at busier zones), then boarding, then the trip."""
    _, facts, t = city
    w = t.select(
        "PULocationID",
        (pl.col("on_scene_datetime") - pl.col("request_datetime")).dt.total_seconds().alias("wait"),
        (pl.col("pickup_datetime") - pl.col("on_scene_datetime")).dt.total_seconds().alias("boarding"),
        ((pl.col("dropoff_datetime") - pl.col("pickup_datetime")).dt.total_seconds() - pl.col("trip_time"))
        .alias("rest"))
    has = w.filter(pl.col("wait").is_not_null())
    assert has["wait"].min() >= 1 and 0 < w["wait"].null_count() < 0.01 * ROWS  # a few rows lack on_scene
    assert has["boarding"].is_between(*hvfhv.BOARDING_S).all() and (w["rest"] == 0).all()
    doc = facts["wait_to_pickup"]
    assert (doc["distribution"], doc["median_s"], doc["sigma"]) == ("lognormal", 240.0, 0.5)
    medians = {int(z): m for z, m in doc["median_s_by_zone"].items()}
    busiest = has.group_by("PULocationID").agg(pl.col("wait").median().alias("m"), pl.len().alias("n")) \
        .filter(pl.col("PULocationID").is_in(list(medians))).sort("n", descending=True).head(5)
    for z, m, n in busiest.iter_rows():
        assert n > 300
        # the sample median's standard error is about 1.25 sigma / sqrt(n) of the median: under 4% here
        assert m == pytest.approx(medians[z], rel=0.12), z
    assert all(120 <= m <= 240 for m in medians.values())  # the paper's 20 are busier than the median zone
    assert has["wait"].median() == pytest.approx(np.median(list(medians.values())), rel=0.15)


def test_the_companies_and_flags_have_their_shares(city):
    t = city[2]
    shares = dict(t["hvfhs_license_num"].value_counts(normalize=True).iter_rows())
    assert set(shares) == set(hvfhv.COMPANY_SHARES)
    for c, share in hvfhv.COMPANY_SHARES.items():
        assert shares[c] == pytest.approx(share, abs=0.01), c
    yes = {f: float((t[f] == "Y").mean()) for f in hvfhv.FLAGS}
    assert yes["shared_request_flag"] == pytest.approx(hvfhv.SHARED_REQUEST_SHARE, abs=0.01)
    assert 0 < yes["shared_match_flag"] < yes["shared_request_flag"]
    assert 0 < yes["access_a_ride_flag"] < 0.01 and 0 < yes["wav_match_flag"] <= yes["wav_request_flag"] < 0.01
    assert t.filter(pl.col("hvfhs_license_num") != "HV0003")["originating_base_num"].null_count() == \
        t.filter(pl.col("hvfhs_license_num") != "HV0003").height
    assert (t["base_passenger_fare"] >= hvfhv.FARE["minimum"]).all() and t["airport_fee"].null_count() == ROWS


def test_clean_takes_it_on_the_request_clock(city):
    out = city[0]
    kept, funnel, _ = clean.run(P.section("clean"), "Manhattan", out / "trips.parquet", out / "taxi_zone_lookup.csv",
                                2019, 12, demand=REQUEST, service="fhvhv")
    steps = {s["name"]: s["rows"] for s in funnel["steps"]}
    assert steps["raw"] == ROWS and 0 < steps["weekdays"] < steps["clean"] < steps["manhattan"]
    failed = {r["name"]: r["failed"] for r in funnel["rules"]}
    # exactly the yellow month's dirt that the HVFHV rules test (the rest of its dirt is clean HVFHV)
    dirty = city[1]["categories"]["dirty"]
    assert (failed["trip_time"], failed["trip_miles"], failed["in_month"]) == \
        (dirty["trip_time"], dirty["distance"], dirty["outside_month"])
    assert failed["company"] == 0
    assert funnel["layouts"] == {"2019-12": LAYOUT_24} and funnel["arrival_time"] == "request"
    assert kept["pickup"].dt.hour().unique().to_list() == [8]


def test_several_months_are_each_their_own_file(tmp_path):
    facts = generate_months(tmp_path, rows=10_000, seed=0, months=[(2019, 11), (2019, 12)], service="fhvhv")
    assert facts["months"] == ["2019-11", "2019-12"] and facts["service"] == "fhvhv"
    for m in facts["months"]:
        assert header(tmp_path / "trips.parquet" / f"{m}.parquet") == LAYOUT_24


def test_the_download_stage_writes_it_from_params(tmp_path):
    p = P.view(DownloadView, {"data.service": "fhvhv", "data.sample_rows_fhvhv": 10_000})
    manifest = download.run(p, raw_dir=tmp_path / "raw", cache_dir=tmp_path / "cache")
    assert manifest["service"] == "fhvhv" and manifest["rows"] == 10_000
    assert manifest["generator"]["edition"] == "fhvhv"
    assert json.loads((tmp_path / "raw/manifest.json").read_text()) == manifest
    assert header(tmp_path / "raw/trips.parquet") == LAYOUT_24


def test_the_default_month_sizes_are_the_real_months(tmp_path):
    """The yellow default is the paper's December 2019; the HVFHV one a High Volume FHV month's size (about
    20 million trips)."""
    data = P.BASE["data"]
    assert data["sample_rows"] == 6_896_317 and data["sample_rows_fhvhv"] == 20_000_000
    assert "sample_rows_fhvhv: 20000000" in (REPO / "params.yaml").read_text()


def test_too_few_rows_name_the_fhvhv_parameter(tmp_path):
    with pytest.raises(UserError, match=r"^data\.sample_rows_fhvhv: expected an integer of at least 10,000"):
        generate(tmp_path, rows=9_999, seed=0, service="fhvhv")
    with pytest.raises(UserError, match="data.sample_rows_fhvhv"):
        P.view(DownloadView, {"data.service": "fhvhv", "data.sample_rows_fhvhv": 5})
