"""The High Volume FHV records as a data service: both layouts read by their headers, the HVFHV cleaning
rules with known answers, the arrival clock, and one-line errors for what does not fit."""

from __future__ import annotations

import json
import subprocess
import sys

import polars as pl
import pytest

from common.contracts import modelling_set
from common.errors import UserError
from pipeline import clean, download
from pipeline.clean import run
from pipeline.fhvhv import LAYOUT_7, LAYOUT_24, scan_fhvhv
from pipeline.schema import DemandParams, DownloadView
from pipeline.tlc import origin_label
from tests import params as P
from tests.fhvhvfixtures import D, trip7, trip24, write
from tests.helpers import REAL_DIR, REPO, requires_real, stage_error
from tests.tlcfixtures import trip, write_lookup, write_trips

HEAD = REAL_DIR / "heads" / "fhvhv_tripdata_2019-02.14rows.csv"
PICKUP = DemandParams(bins=[["08:00", "09:00"]], arrival_time="pickup")
REQUEST = DemandParams(bins=[["08:00", "09:00"]], arrival_time="request")


def clean_params(**fhvhv):
    base = P.BASE["clean"]
    return P.section("clean", fhvhv={**base["fhvhv"], **fhvhv})


def funnel_of(tmp_path, rows, layout, p=None, demand=PICKUP, name="t.parquet"):
    trips = write(tmp_path / name, rows, layout)
    kept, funnel, _ = run(p or clean_params(), "Manhattan", trips, write_lookup(tmp_path / "l.csv"), 2019, 12,
                          demand=demand, service="fhvhv")
    return kept, {s["name"]: s["rows"] for s in funnel["steps"]}, {r["name"]: r["failed"] for r in funnel["rules"]}, \
        funnel


def one_line(exc: BaseException) -> str:
    msg = str(exc)
    assert "\n" not in msg and "Traceback" not in msg, msg
    return msg


# ------------------------------------------------------------------ the real 2019 head
@requires_real
@pytest.mark.realdata
def test_the_real_seven_column_head_is_read_as_it_is():
    f = scan_fhvhv(HEAD)
    df = f.frame.collect()
    assert f.layout == LAYOUT_7 and df.height == 14
    assert df["company"].value_counts().sort("company").rows() == [("HV0002", 1), ("HV0003", 7), ("HV0005", 6)]
    assert df["sr_flag"].to_list().count(1) == 1 and df["sr_flag"].null_count() == 13
    assert df["pickup"].min() == D(2019, 2, 1, 0, 1, 11) and df["dropoff"].max() == D(2019, 2, 1, 1, 28, 29)


@requires_real
@pytest.mark.realdata
def test_the_real_head_through_the_funnel(tmp_path):
    """Friday 1 Feb 2019 after midnight: by the real lookup, four trips stay in Manhattan (261->234, 87->87,
    161->148, 263->229), each 205 to 2,215 s long; the head has no miles, so that rule is not applied."""
    demand = DemandParams(bins=[["00:00", "01:00"]], arrival_time="pickup")
    kept, funnel, _ = run(clean_params(), "Manhattan", HEAD, REAL_DIR / "taxi+_zone_lookup.csv", 2019, 2,
                          demand=demand, service="fhvhv")
    steps = {s["name"]: s["rows"] for s in funnel["steps"]}
    assert steps == {"raw": 14, "window": 14, "manhattan": 4, "clean": 4, "before_holiday": 4, "weekdays": 4}
    assert sorted(kept["trip_time_s"].to_list()) == [205, 1224, 1807, 2215]
    assert kept["trip_distance"].null_count() == 4
    assert funnel["service"] == "fhvhv" and funnel["layouts"] == {"2019-02": LAYOUT_7}
    assert [s["name"] for s in funnel["not_applied"]] == ["trip_miles"]


# ------------------------------------------------------------ 24 columns, every rule
ROWS_24 = [
    trip24(),                                          # kept
    trip24(trip_time=60), trip24(trip_time=7200),      # kept: the bounds are inclusive
    trip24(trip_miles=0.1), trip24(trip_miles=20.0),   # kept
    trip24(trip_time=59), trip24(trip_time=7201), trip24(trip_time=None),       # trip_time (not dropoff - pickup)
    trip24(trip_miles=0.0), trip24(trip_miles=20.01),                          # trip_miles
    trip24(hvfhs_license_num="HV0004"),                                        # company (Via not chosen)
    trip24(shared_match_flag="Y"),                                             # shared_match
    trip24(access_a_ride_flag="Y"),                                            # access_a_ride
    trip24(request_datetime=D(2019, 11, 4, 8, 10), pickup_datetime=D(2019, 11, 4, 8, 15),
           dropoff_datetime=D(2019, 11, 4, 8, 27)),                             # in_month
    trip24(pickup_datetime=D(2019, 12, 2, 9, 0), dropoff_datetime=D(2019, 12, 2, 9, 12)),   # window: 09:00 out
    trip24(pickup_datetime=D(2019, 12, 2, 7, 59, 59), dropoff_datetime=D(2019, 12, 2, 8, 12)),  # window
    trip24(DOLocationID=132),                                                  # manhattan: to JFK
    trip24(request_datetime=D(2019, 12, 23, 8, 10), pickup_datetime=D(2019, 12, 23, 8, 15),
           dropoff_datetime=D(2019, 12, 23, 8, 27)),                           # before_holiday
    trip24(request_datetime=D(2019, 12, 7, 8, 10), pickup_datetime=D(2019, 12, 7, 8, 15),
           dropoff_datetime=D(2019, 12, 7, 8, 27)),                            # weekdays: a Saturday
]
EXCLUDING = dict(companies=["HV0003", "HV0005"], exclude_shared_matched=True, exclude_access_a_ride=True)


@pytest.mark.parametrize("name", ["t.parquet", "t.csv"])
def test_every_rule_of_the_24_column_layout_with_hand_counts(tmp_path, name):
    kept, steps, failed, funnel = funnel_of(tmp_path, ROWS_24, LAYOUT_24, clean_params(**EXCLUDING), name=name)
    assert steps == {"raw": 19, "window": 17, "manhattan": 16, "clean": 7, "before_holiday": 6, "weekdays": 5}
    assert failed == {"trip_time": 3, "trip_miles": 2, "company": 1, "shared_match": 1, "access_a_ride": 1,
                      "in_month": 1}
    assert sorted(kept["trip_time_s"].to_list()) == [60, 720, 720, 720, 7200]  # trip_time where present
    assert sorted(kept["trip_distance"].to_list()) == [0.1, 1.8, 1.8, 1.8, 20.0]
    assert (kept["pickup"] == D(2019, 12, 2, 8, 15)).all()
    assert funnel["layouts"] == {"2019-12": LAYOUT_24} and funnel["not_applied"] == []
    assert funnel["companies"] == ["HV0003", "HV0005"] and funnel["arrival_time"] == "pickup"


def test_the_optional_exclusions_are_off_by_default(tmp_path):
    """The params' default: every company, shared and access-a-ride trips kept (no such rules)."""
    kept, steps, failed, _ = funnel_of(tmp_path, ROWS_24, LAYOUT_24)
    assert set(failed) == {"trip_time", "trip_miles", "company", "in_month"}
    assert steps["clean"] == 16 - 3 - 2 - 1 and kept.height == 8


# ------------------------------------------------------------- 7 columns, every rule
ROWS_7 = [
    trip7(),                                                                  # kept
    trip7(SR_Flag=0),                                                         # kept: not 1
    trip7(dropoff_datetime=D(2019, 12, 2, 8, 16)),                            # kept: 60 s
    trip7(dropoff_datetime=D(2019, 12, 2, 8, 15, 59)),                        # trip_time: 59 s
    trip7(dropoff_datetime=D(2019, 12, 2, 10, 15, 1)),                        # trip_time: 7,201 s
    trip7(dropoff_datetime=None),                                             # trip_time: null
    trip7(SR_Flag=1),                                                         # shared_match
    trip7(hvfhs_license_num="HV0002"),                                        # company
    trip7(hvfhs_license_num=None),                                            # company: null
    trip7(PULocationID=1),                                                    # manhattan: from EWR
]


@pytest.mark.parametrize("name", ["t.parquet", "t.csv"])
def test_every_rule_of_the_seven_column_layout_with_hand_counts(tmp_path, name):
    kept, steps, failed, funnel = funnel_of(tmp_path, ROWS_7, LAYOUT_7, clean_params(**EXCLUDING), name=name)
    assert steps == {"raw": 10, "window": 10, "manhattan": 9, "clean": 3, "before_holiday": 3, "weekdays": 3}
    assert failed == {"trip_time": 3, "company": 2, "shared_match": 1, "in_month": 0}
    assert sorted(kept["trip_time_s"].to_list()) == [60, 720, 720]  # dropoff - pickup
    assert kept["trip_distance"].null_count() == 3
    assert funnel["layouts"] == {"2019-12": LAYOUT_7}
    assert [(s["name"], s["param"]) for s in funnel["not_applied"]] == [
        ("trip_miles", "clean.fhvhv.trip_miles"), ("access_a_ride", "clean.fhvhv.exclude_access_a_ride")]
    assert "not applied: clean.fhvhv.trip_miles" in clean.funnel_table(funnel)


# ----------------------------------------------------------------- the arrival clock
CLOCK_ROWS = [
    trip24(request_datetime=D(2019, 12, 2, 7, 58), pickup_datetime=D(2019, 12, 2, 8, 5),
           dropoff_datetime=D(2019, 12, 2, 8, 20), trip_time=900),    # picked up in the window, requested before
    trip24(request_datetime=D(2019, 12, 2, 8, 50), pickup_datetime=D(2019, 12, 2, 9, 2),
           dropoff_datetime=D(2019, 12, 2, 9, 30), trip_time=1680),   # requested in the window, picked up after
    trip24(),                                                        # both in it: requested 08:10, picked up 08:15
]


def test_the_request_clock_moves_arrivals_to_the_request_times(tmp_path):
    by_pickup, _, _, f_pickup = funnel_of(tmp_path, CLOCK_ROWS, LAYOUT_24)
    by_request, _, _, f_request = funnel_of(tmp_path, CLOCK_ROWS, LAYOUT_24, demand=REQUEST)
    assert by_pickup["pickup"].to_list() == [D(2019, 12, 2, 8, 5), D(2019, 12, 2, 8, 15)]
    assert by_request["pickup"].to_list() == [D(2019, 12, 2, 8, 10), D(2019, 12, 2, 8, 50)]
    # the rest of the trip is its own: places, trip time and dropoff unchanged
    assert by_request["trip_time_s"].to_list() == [720, 1680]
    assert by_request["dropoff"].to_list() == [D(2019, 12, 2, 8, 27), D(2019, 12, 2, 9, 30)]
    assert modelling_set.of(f_request) == modelling_set.Provenance("fhvhv", "request", {"2019-12": LAYOUT_24})
    assert modelling_set.of(f_pickup).arrival_time == "pickup"


def test_the_yellow_funnel_names_no_service():
    """The default run's funnel and model.json are the files they were: the default writes no field."""
    assert modelling_set.fields(modelling_set.DEFAULT) == {}
    assert modelling_set.of({"steps": []}) == modelling_set.DEFAULT


# ---------------------------------------------------------------------- bad inputs
def test_a_yellow_file_under_fhvhv_is_one_line_naming_the_columns(tmp_path):
    trips = write_trips(tmp_path / "yellow.parquet", [trip()])
    with pytest.raises(UserError) as ei:
        run(clean_params(), "Manhattan", trips, write_lookup(tmp_path / "l.csv"), 2019, 12, service="fhvhv")
    msg = one_line(ei.value)
    assert msg.startswith(f"{trips}: not a High Volume FHV trips file")
    assert "hvfhs_license_num, dispatching_base_num, pickup_datetime" in msg and "missing " in msg
    assert "it is a yellow-taxi file" in msg


def test_an_hvfhv_file_under_yellow_is_one_line_naming_the_columns(tmp_path):
    trips = write(tmp_path / "hv.parquet", [trip24()], LAYOUT_24)
    with pytest.raises(UserError) as ei:
        run(P.section("clean"), "Manhattan", trips, write_lookup(tmp_path / "l.csv"), 2019, 12)
    msg = one_line(ei.value)
    assert "missing required column(s) tpep_pickup_datetime" in msg and "set data.service: fhvhv" in msg


def test_request_with_the_seven_column_layout_is_one_line(tmp_path):
    with pytest.raises(UserError) as ei:
        funnel_of(tmp_path, [trip7()], LAYOUT_7, demand=REQUEST)
    msg = one_line(ei.value)
    assert "demand.arrival_time is 'request'" in msg and "no request_datetime" in msg and "24-column" in msg


def test_the_clean_stage_refuses_request_on_a_seven_column_month(tmp_path, monkeypatch, capsys):
    P.write(tmp_path, {"data.service": "fhvhv", "data.source": "local", "demand.arrival_time": "request",
                       "data.local.trips": "/x/t.parquet", "data.local.zones": "/x/z.zip",
                       "data.local.lookup": "/x/l.csv"})
    raw = tmp_path / "data/raw"
    raw.mkdir(parents=True)
    write(raw / "trips.parquet", [trip7()], LAYOUT_7)
    write_lookup(raw / "taxi_zone_lookup.csv")
    (raw / "manifest.json").write_text(json.dumps({"source": "local", "service": "fhvhv", "year": 2019,
                                                   "month": 12, "files": []}))
    monkeypatch.chdir(tmp_path)
    err = stage_error(clean.main, capsys)
    assert "demand.arrival_time is 'request'" in err and "the 2019 seven-column layout" in err


def test_the_download_stage_refuses_a_yellow_file_under_fhvhv(tmp_path, monkeypatch, capsys):
    trips = write_trips(tmp_path / "yellow.parquet", [trip()])
    params = P.write(tmp_path / "params.yaml", {
        "data.service": "fhvhv", "data.source": "local", "data.local.trips": str(trips),
        "data.local.zones": str(tmp_path / "z.zip"), "data.local.lookup": str(write_lookup(tmp_path / "l.csv"))})
    monkeypatch.chdir(tmp_path)
    err = stage_error(lambda: download.main(["--params", str(params)]), capsys)
    assert "data.local.trips" in err and "not a High Volume FHV trips file" in err
    assert not (tmp_path / "data/raw").exists()


def _config(tmp_path, changes: dict) -> str:
    path = P.write(tmp_path / "params.yaml", changes)
    r = subprocess.run([sys.executable, "-m", "config", str(path)], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    return r.stderr


def test_an_unknown_company_is_one_line(tmp_path):
    err = _config(tmp_path, {"clean.fhvhv.companies": ["HV0003", "HV0009"]})
    assert "'clean.fhvhv.companies'" in err and "unknown company 'HV0009'" in err and "HV0005 (Lyft)" in err


def test_a_month_before_the_hvfhv_records_is_one_line(tmp_path):
    err = _config(tmp_path, {"data.service": "fhvhv", "data.source": "tlc", "data.year": 2019, "data.month": 1})
    assert "2019-01 is before 2019-02" in err and "High Volume FHV" in err
    with pytest.raises(UserError, match="2019-01 is before 2019-02"):
        P.view(DownloadView, {"data.service": "fhvhv", "data.source": "tlc",
                              "data.months": ["2019-01", "2019-02"]})


@pytest.mark.parametrize("changes, message", [
    ({"data.service": "taxi"}, "'data.service'.*'yellow' or 'fhvhv'"),
    ({"demand.arrival_time": "request"}, "demand.arrival_time is 'request'.*data.service is 'yellow'"),
    ({"demand.arrival_time": "dropoff"}, "'demand.arrival_time'.*'pickup' or 'request'"),
    ({"data.urls.fhvhv_trips": "ftp://x/{year}"}, "'data.urls.fhvhv_trips'.*http"),
])
def test_bad_service_params_are_one_line(changes, message):
    import config

    with pytest.raises(UserError, match=message) as ei:
        config.validate(P.raw(changes))
    one_line(ei.value)


def test_tlc_downloads_the_hvfhv_template():
    p = P.view(DownloadView, {"data.service": "fhvhv", "data.source": "tlc", "data.months": "2019-02..2019-03"})
    urls = download.tlc_urls(p)
    assert urls["trips.parquet/2019-02.parquet"] == \
        "https://d37ci6vzurychx.cloudfront.net/trip-data/fhvhv_tripdata_2019-02.parquet"
    assert p.data.trips_url_param == "data.urls.fhvhv_trips"


def test_later_stages_name_a_downloaded_hvfhv_month_by_its_template():
    url = "https://tlc.example/fhvhv_tripdata_2019-12.parquet"
    manifest = {"source": "tlc", "service": "fhvhv", "year": 2019, "month": 12,
                "files": [{"name": "trips.parquet", "url": url}]}
    assert origin_label("data/raw/trips.parquet", manifest) == \
        f"data.urls.fhvhv_trips ({url}, downloaded to data/raw/trips.parquet)"


def test_a_rule_that_empties_the_step_names_its_hvfhv_parameter(tmp_path):
    with pytest.raises(clean.EmptyStep) as ei:
        funnel_of(tmp_path, [trip24(hvfhs_license_num="HV0004")] * 2, LAYOUT_24, clean_params(companies=["HV0003"]))
    msg = one_line(ei.value)
    assert "every row fails clean.fhvhv.companies (expected hvfhs_license_num in ['HV0003'], found HV0004 (2 rows))" \
        in msg
