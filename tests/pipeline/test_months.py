"""Several months (``data.months``): the parameter, the three sources, clean month by month, end to end.

The sample city makes any month on its own calendar, and a month's file does not depend on the
other months (December 2019 among three is the file it is alone). ``clean`` reads one month at
a time (checked by structure, not by a timed or memory threshold) and reports the funnel per
month and in total. The end-to-end test runs the data half under ``dvc repro`` on three small
sample months.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import zipfile
from pathlib import Path

import polars as pl
import pytest
import yaml

from common.errors import UserError
from pipeline import clean, download
from pipeline.clean import EmptyStep, MonthFile, run, run_months
from pipeline.samplecity import generate
from pipeline.tlc import manifest_months, origin_label, trips_names
from tests import params as P
from tests.pipeline.test_download import raw_params, stage, view
from tests.pipeline.test_http import server  # noqa: F401  (fixture)
from tests.tlcfixtures import trip, write_lookup, write_trips
from tests.workspace import audit_env, dvc, make_workspace

THREE = ["2019-10", "2019-11", "2019-12"]
ROWS = 10_000  # per month: the generator's floor, every category still present
CLEAN = P.section("clean")
D = dt.datetime


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def one_line_error(raw: dict) -> str:
    with pytest.raises(UserError) as ei:
        view(raw)
    msg = str(ei.value)
    assert "\n" not in msg, msg
    return msg


# ------------------------------------------------------------------------ the parameter
@pytest.mark.parametrize("value, months", [
    (None, [(2019, 12)]),
    (["2019-12", "2019-10", "2019-11"], [(2019, 10), (2019, 11), (2019, 12)]),  # sorted
    (["2019-11"], [(2019, 11)]),
    ("2019-11..2020-02", [(2019, 11), (2019, 12), (2020, 1), (2020, 2)]),
])
def test_months_forms(value, months):
    assert view(raw_params(months=value)).data.month_list == months


@pytest.mark.parametrize("value, pattern", [
    (["2019-13"], "not a month"),
    (["2019-10", "2019-10"], "2019-10 more than once"),
    (["201910"], '"YYYY-MM"'),
    ([2019], '"YYYY-MM"'),
    ([], "non-empty"),
    ("2019-12", "non-empty list"),
    ("2019-12..2019-10", "ends before it starts"),
    (["2008-12"], "outside 2009-2100"),
])
def test_bad_months_are_one_line_naming_the_key(value, pattern):
    msg = one_line_error(raw_params(months=value))
    assert "'data.months'" in msg and pattern in msg


def test_local_trips_must_be_one_per_month():
    loc = {"trips": "/x/a.parquet", "zones": "/x/z.zip", "lookup": "/x/l.csv"}
    msg = one_line_error(raw_params(source="local", months=THREE, local=loc))
    assert "data.local.trips" in msg and "got 1 file for the 3 months of data.months" in msg
    msg = one_line_error(raw_params(source="local", local={**loc, "trips": ["/x/a.parquet", "/x/b.parquet"]}))
    assert "data.local.trips" in msg and "got 2 files for one month (2019-12" in msg
    p = view(raw_params(source="local", months=THREE, local={**loc, "trips": ["/a", "/b", "/c"]}))
    assert p.data.local.trips == ["/a", "/b", "/c"]


def test_tlc_template_must_name_the_month():
    urls = {**P.BASE["data"]["urls"], "trips": "https://example.org/yellow.parquet"}
    msg = one_line_error(raw_params(source="tlc", months=THREE, urls=urls))
    assert "data.urls.trips" in msg and "{month}" in msg


# ------------------------------------------------------------------------- sample city
@pytest.fixture(scope="module")
def city3(tmp_path_factory):
    """download's sample source for three months (10,000 rows each), and its manifest."""
    root = tmp_path_factory.mktemp("city3")
    manifest = stage(root, view(raw_params(months=THREE, sample_rows=ROWS)))
    return root / "data" / "raw", manifest


def test_sample_months_layout_and_manifest(city3):
    raw, man = city3
    assert sorted(p.name for p in (raw / "trips.parquet").iterdir()) == [f"{m}.parquet" for m in THREE]
    assert (man["year"], man["month"], man["months"]) == (2019, 10, THREE)
    names = [f["name"] for f in man["files"]]
    assert names == [f"trips.parquet/{m}.parquet" for m in THREE] + ["taxi_zones.zip", "taxi_zone_lookup.csv"]
    assert manifest_months(man) == [(2019, 10), (2019, 11), (2019, 12)]
    assert list(man["generator"]["by_month"]) == THREE and man["generator"]["rows"] == ROWS


def test_december_among_months_is_the_month_alone(city3, tmp_path):
    raw, _ = city3
    generate(tmp_path, rows=ROWS, seed=0)
    assert (raw / "trips.parquet/2019-12.parquet").read_bytes() == (tmp_path / "trips.parquet").read_bytes()
    for name in ("taxi_zones.zip", "taxi_zone_lookup.csv"):
        assert (raw / name).read_bytes() == (tmp_path / name).read_bytes()


def test_sample_months_are_deterministic(city3, tmp_path):
    raw, _ = city3
    stage(tmp_path, view(raw_params(months=THREE, sample_rows=ROWS)))
    assert tree(tmp_path / "data" / "raw") == tree(raw)


def test_each_month_has_its_own_calendar(city3):
    """Pickups fall in their file's month (but for the strays of real files), and the month's weekend is its own."""
    raw, _ = city3
    for m in THREE:
        df = pl.read_parquet(raw / f"trips.parquet/{m}.parquet")
        month = df["tpep_pickup_datetime"].dt.strftime("%Y-%m")
        assert (month == m).mean() > 0.99
        first_weeks = df["tpep_pickup_datetime"].dt.day() <= 21  # December's holidays are quiet on any day
        window = df.filter((month == m) & first_weeks & (df["tpep_pickup_datetime"].dt.hour() == 8))
        per_day = window.group_by(window["tpep_pickup_datetime"].dt.date().alias("d")).len()
        quiet = {d.weekday() for d, n in per_day.iter_rows() if n < per_day["len"].median() / 2}
        assert quiet == {5, 6}, (m, quiet)  # Saturdays and Sundays are the quiet days, whatever the month


def month_files(raw: Path, manifest: dict) -> list[MonthFile]:
    months = manifest_months(manifest)
    return [MonthFile(y, mo, raw / name, str(raw / name)) for (y, mo), name in zip(months, trips_names(months))]


def test_funnel_per_month_sums_to_the_total_and_is_the_generators(city3):
    raw, man = city3
    kept, funnel, daily = run_months(CLEAN, "Manhattan", month_files(raw, man), raw / "taxi_zone_lookup.csv")
    assert funnel["months"] == THREE and [b["month"] for b in funnel["by_month"]] == THREE
    for k, step in enumerate(funnel["steps"]):
        assert step["rows"] == sum(b["steps"][k]["rows"] for b in funnel["by_month"]) > 0
    for k, rule in enumerate(funnel["rules"]):
        assert rule["failed"] == sum(b["rules"][k]["failed"] for b in funnel["by_month"])
    for b in funnel["by_month"]:
        expected = man["generator"]["by_month"][b["month"]]["expected_funnel"]
        assert {s["name"]: s["rows"] for s in b["steps"]} == expected
    assert kept.height == funnel["steps"][-1]["rows"]
    assert kept["pickup"].is_sorted() and set(kept["date"].dt.strftime("%Y-%m")) == set(THREE)
    assert daily["date"].is_sorted() and daily["rows"].sum() == funnel["steps"][3]["rows"]
    # October and November are before the holiday cut-off: their weekdays are all in the modelling set.
    octo = kept.filter(pl.col("date").dt.month() == 10)["date"].unique()
    assert octo.len() == 23 and set(octo.dt.weekday()) == {1, 2, 3, 4, 5}


def test_december_alone_keeps_todays_funnel(city3):
    """One month: the funnel has ``month`` and no per-month block; its counts are the month's block of several."""
    raw, man = city3
    _, several, _ = run_months(CLEAN, "Manhattan", month_files(raw, man), raw / "taxi_zone_lookup.csv")
    _, alone, _ = run(CLEAN, "Manhattan", raw / "trips.parquet/2019-12.parquet", raw / "taxi_zone_lookup.csv",
                      2019, 12)
    assert list(alone) == ["steps", "rules", "month", "borough", "window", "weekdays", "holiday_cutoff"]
    assert alone["month"] == "2019-12"
    dec = several["by_month"][2]
    assert (dec["steps"], dec["rules"]) == (alone["steps"], alone["rules"])


def test_clean_holds_one_month_of_window_rows_at_a_time(city3, monkeypatch):
    """Structure, not a memory threshold: one streaming pass per month file, each giving that month's window only."""
    raw, man = city3
    calls = []
    real = clean.window_rows

    def spy(lf, window, label):
        n, rows = real(lf, window, label)
        calls.append((label, rows.height))
        return n, rows

    monkeypatch.setattr(clean, "window_rows", spy)
    _, funnel, _ = run_months(CLEAN, "Manhattan", month_files(raw, man), raw / "taxi_zone_lookup.csv")
    assert [label for label, _ in calls] == [str(raw / f"trips.parquet/{m}.parquet") for m in THREE]
    assert [h for _, h in calls] == [b["steps"][1]["rows"] for b in funnel["by_month"]]
    assert max(h for _, h in calls) < funnel["steps"][1]["rows"]


def test_a_month_that_a_step_empties_is_named_with_the_whole_funnel(tmp_path):
    nov = write_trips(tmp_path / "2019-11.parquet", [trip()] * 3)  # December's trips in November's file
    dec = write_trips(tmp_path / "2019-12.parquet", [trip()] * 2)
    files = [MonthFile(2019, 11, nov, "nov-file"), MonthFile(2019, 12, dec, "dec-file")]
    with pytest.raises(EmptyStep) as ei:
        run_months(CLEAN, "Manhattan", files, write_lookup(tmp_path / "l.csv"))
    msg = str(ei.value)
    assert msg.startswith("nov-file: no rows left after step 'clean'") and "every row fails data.months" in msg
    assert "tpep_pickup_datetime in 2019-11" in msg
    funnel = ei.value.funnel
    assert [s["rows"] for s in funnel["steps"]][:4] == [5, 5, 5, 2]
    assert [b["steps"][3]["rows"] for b in funnel["by_month"]] == [0, 2]


# ------------------------------------------------------------------------- local and tlc
def small_inputs(d: Path) -> dict[str, Path]:
    """Trips of November and December (two valid rows each), a stub zone zip and a lookup."""
    d.mkdir(parents=True, exist_ok=True)
    nov = [trip(tpep_pickup_datetime=D(2019, 11, 4, 8, 15), tpep_dropoff_datetime=D(2019, 11, 4, 8, 27))] * 2
    zones = d / "zones.zip"
    with zipfile.ZipFile(zones, "w") as zf:
        for ext in ("shp", "shx", "dbf"):
            zf.writestr(f"taxi_zones.{ext}", b"stub")
    return {"nov": write_trips(d / "nov.parquet", nov), "dec": write_trips(d / "dec.parquet", [trip()] * 2),
            "zones": zones, "lookup": write_lookup(d / "lookup.csv")}


def test_local_source_takes_one_file_per_month(tmp_path):
    f = small_inputs(tmp_path / "in")
    loc = {"trips": [str(f["nov"]), str(f["dec"])], "zones": str(f["zones"]), "lookup": str(f["lookup"])}
    man = stage(tmp_path, view(raw_params(source="local", months=["2019-11", "2019-12"], local=loc)))
    raw = tmp_path / "data" / "raw"
    assert (raw / "trips.parquet/2019-11.parquet").read_bytes() == f["nov"].read_bytes()
    assert (raw / "trips.parquet/2019-12.parquet").read_bytes() == f["dec"].read_bytes()
    assert [(e["name"], e.get("path")) for e in man["files"][:2]] == [
        ("trips.parquet/2019-11.parquet", str(f["nov"])), ("trips.parquet/2019-12.parquet", str(f["dec"]))]
    # Messages about a month's copy name the user's file it came from.
    label = origin_label(Path("data/raw/trips.parquet/2019-11.parquet"), man)
    assert label == f"data.local.trips ({f['nov']}, copied to data/raw/trips.parquet/2019-11.parquet)"
    _, funnel, _ = run_months(CLEAN, "Manhattan", month_files(raw, man), raw / "taxi_zone_lookup.csv")
    assert [b["steps"][-1]["rows"] for b in funnel["by_month"]] == [2, 2]


def test_local_missing_month_file_names_its_entry(tmp_path):
    f = small_inputs(tmp_path / "in")
    loc = {"trips": [str(f["nov"]), str(tmp_path / "nope.parquet")], "zones": str(f["zones"]),
           "lookup": str(f["lookup"])}
    with pytest.raises(UserError, match=r"data\.local\.trips\[1\]: trips parquet not found"):
        stage(tmp_path, view(raw_params(source="local", months=["2019-11", "2019-12"], local=loc)))
    assert not (tmp_path / "data" / "raw").exists()


def tlc_urls(srv, f, *nov_actions) -> dict:
    srv.add("/trip-data/yellow_tripdata_2019-11.parquet", f["nov"].read_bytes(), *nov_actions)
    srv.add("/trip-data/yellow_tripdata_2019-12.parquet", f["dec"].read_bytes())
    srv.add("/misc/taxi_zones.zip", f["zones"].read_bytes())
    srv.add("/misc/taxi_zone_lookup.csv", f["lookup"].read_bytes())
    return {"trips": srv.url("/trip-data/yellow_tripdata_{year:04d}-{month:02d}.parquet"),
            "fhvhv_trips": srv.url("/trip-data/fhvhv_tripdata_{year:04d}-{month:02d}.parquet"),
            "zones": srv.url("/misc/taxi_zones.zip"), "lookup": srv.url("/misc/taxi_zone_lookup.csv")}


FAST_HTTP = {"connect_timeout_s": 2.0, "read_timeout_s": 2.0, "retries": 1, "backoff_s": 0.001}


def test_tlc_fetches_each_months_url(server, tmp_path):  # noqa: F811
    f = small_inputs(tmp_path / "in")
    urls = tlc_urls(server, f)
    raw = raw_params(source="tlc", months=["2019-11", "2019-12"], urls=urls, http=FAST_HTTP)
    man = stage(tmp_path, view(raw))
    raw = tmp_path / "data" / "raw"
    for m, src in (("2019-11", "nov"), ("2019-12", "dec")):
        assert (raw / f"trips.parquet/{m}.parquet").read_bytes() == f[src].read_bytes()
        assert len(server.requests(f"/trip-data/yellow_tripdata_{m}.parquet")) == 1
    assert [e["url"] for e in man["files"][:2]] == [server.url(f"/trip-data/yellow_tripdata_{m}.parquet")
                                                    for m in ("2019-11", "2019-12")]


def test_tlc_404_of_one_month_names_that_month(server, tmp_path):  # noqa: F811
    f = small_inputs(tmp_path / "in")
    urls = tlc_urls(server, f, "404")
    raw = raw_params(source="tlc", months=["2019-11", "2019-12"], urls=urls, http=FAST_HTTP)
    with pytest.raises(UserError) as ei:
        stage(tmp_path, view(raw))
    msg = str(ei.value)
    assert "HTTP 404" in msg and "yellow_tripdata_2019-11.parquet" in msg and "is 2019-11 published" in msg
    assert "check data.months" in msg and not (tmp_path / "data" / "raw").exists()


# -------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_three_months_offline_through_demand(tmp_path):
    """``dvc repro demand`` on three small sample months: the data half runs, reads only its deps, and
    fits the weekdays of all three months."""
    root = make_workspace(tmp_path / "ws", {"data.months": THREE, "data.sample_rows": 20_000})
    log = tmp_path / "reads.log"
    dvc("repro", "demand", cwd=root, extra_env=audit_env(root, log))
    funnel = json.loads((root / "results/clean/funnel.json").read_text())
    assert funnel["months"] == THREE
    for k, step in enumerate(funnel["steps"]):
        assert step["rows"] == sum(b["steps"][k]["rows"] for b in funnel["by_month"])
    trips = pl.read_parquet(root / "data/clean/trips.parquet")
    days = sorted(trips["date"].unique().to_list())
    assert {d.month for d in days} == {10, 11, 12} and all(d.weekday() < 5 for d in days)
    selection = json.loads((root / "results/fit/selected_zones.json").read_text())
    assert selection["days"] == [d.isoformat() for d in days]
    held = json.loads((root / "results/fit/holdout.json").read_text())["overall"]
    assert held["fit_days"] == selection["days"][:10] and held["days_held_out"] == len(days) - 10
    model = json.loads((root / "data/model/model.json").read_text())
    assert len(model["days"]) == len(days) and model["source"] == "sample"
    # The files the data stages read are their declared deps (the months' files under data/raw/trips.parquet).
    stages = yaml.safe_load((root / "dvc.yaml").read_text())["stages"]
    reads = [line.split("\t", 1) for line in log.read_text().splitlines()]
    month_reads = {os.path.relpath(p, root) for m, p in reads if m == "pipeline.clean" and "/trips.parquet/" in p}
    assert month_reads == {f"data/raw/trips.parquet/{m}.parquet" for m in THREE}
    for name in ("download", "clean", "fit", "demand"):
        st = stages[name]
        declared = ["params.yaml", *st["deps"], *(next(iter(o)) if isinstance(o, dict) else o for o in st["outs"])]
        for module, path in reads:
            rel = os.path.relpath(path, root)
            if module != st["cmd"].split()[2] or rel.startswith(("..", ".git/", ".dvc/", "tests/audit/")) \
                    or "__pycache__" in rel or "/." in "/" + rel:
                continue  # outside the workspace, DVC's and git's own, and the stages' temporary outputs
            assert any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in declared), f"{name} reads {rel}"
    assert "up to date" in dvc("status", "demand", cwd=root).stdout


@pytest.mark.parametrize("kwargs, param", [
    ({"year": 2009, "month": 1}, "data.year/data.month"),
    ({"year": 2019, "month": 13}, "data.year/data.month"),
])
def test_sample_city_refuses_months_it_cannot_make(tmp_path, kwargs, param):
    with pytest.raises(UserError, match=rf"^{param}: the sample city makes the months from 2009-02 .*data.source=tlc"):
        generate(tmp_path, rows=ROWS, seed=0, **kwargs)
    with pytest.raises(UserError, match=r"^data.months: the sample city makes the months from 2009-02"):
        download.generate_months(tmp_path, rows=ROWS, seed=0, months=[(2009, 1), (2009, 2)])
    assert list(tmp_path.iterdir()) == []
