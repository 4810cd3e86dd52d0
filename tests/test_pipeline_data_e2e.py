"""End to end: the data half of the DVC pipeline on the sample city, from a fresh copy.

One workspace (a 400,000-row month: the full calibrated 8-9 AM window, fewer rows
outside it) is built once for the module; the tests then check the paper's facts,
that a second ``dvc repro`` does nothing, that forced reruns give byte-identical
outputs, bad-input behaviour of the stage commands, and the fits report in Chromium.
"""

from __future__ import annotations

import json
import shutil

import polars as pl
import pytest

from pipeline.io import sha256_file
from tests.browser import inspect_report
from tests.helpers import PAPER_DIR, requires_chromium
from tests.workspace import dvc, make_workspace, run

pytestmark = pytest.mark.slow

ROWS = 400_000
PAPER_FUNNEL = pl.read_csv(PAPER_DIR / "cleaning_funnel_dec2019.csv")["rows_remaining"].to_list()
PAPER_TOP20 = pl.read_csv(PAPER_DIR / "zone_demand_8to9am_weekdays_dec1to21_2019.csv")["LocationID"].head(20).to_list()
DATA_OUTPUTS = [
    "data/raw/trips.parquet", "data/raw/taxi_zones.zip", "data/raw/taxi_zone_lookup.csv", "data/raw/manifest.json",
    "data/clean/trips.parquet", "results/clean/funnel.json", "results/clean/daily_counts.csv",
    "data/zones/zones.csv", "results/zones/summary.json", "results/zones/zone_map.svg",
    "results/fit/zones.csv", "results/fit/daily_means.csv", "results/fit/qq.csv", "results/fit/selected_zones.json",
    "data/model/arrival_rate_per_s.csv", "data/model/mean_interarrival_s.csv", "data/model/mean_trip_time_s.csv",
    "data/model/distance_miles.csv", "data/model/travel_time_s.csv", "data/model/zones.csv", "data/model/model.json",
    "reports/fits.html",
]


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = make_workspace(tmp_path_factory.mktemp("data_e2e"), {"data.sample_rows": ROWS})
    dvc("repro", "report_fits", cwd=root)
    return root


def checksums(root):
    return {p: sha256_file(root / p) for p in DATA_OUTPUTS}


def test_sample_city_recovers_the_papers_facts(ws):
    funnel = json.loads((ws / "results/clean/funnel.json").read_text())
    rows = [s["rows"] for s in funnel["steps"]]
    assert rows[0] == ROWS
    for ours, paper in zip(rows[1:5], PAPER_FUNNEL[1:5]):
        assert abs(ours - paper) <= 0.01 * paper
    selection = json.loads((ws / "results/fit/selected_zones.json").read_text())
    assert sorted(selection["zones"]) == sorted(PAPER_TOP20)
    model = json.loads((ws / "data/model/model.json").read_text())
    assert abs(model["expected_arrivals_per_10h"] - 46_377) <= 0.02 * 46_377
    assert model["source"] == "sample" and len(model["days"]) == 15
    zones = json.loads((ws / "results/zones/summary.json").read_text())
    assert zones["network_zones"] == 64 and zones["outside_network"] == [103, 153, 202]


def test_second_repro_does_nothing_and_forced_rerun_is_byte_identical(ws):
    before = checksums(ws)
    status = dvc("status", "report_fits", cwd=ws).stdout
    assert "up to date" in status, status
    again = dvc("repro", "report_fits", cwd=ws).stdout
    assert "Running stage" not in again, again
    dvc("repro", "--force", "report_fits", cwd=ws)
    assert checksums(ws) == before


def test_stage_commands_fail_cleanly_on_bad_input(ws, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(ws, bad, ignore=shutil.ignore_patterns(".dvc", ".git"))
    trips = bad / "data/raw/trips.parquet"
    trips.write_bytes(trips.read_bytes()[:100_000])
    for out in ("data/clean/trips.parquet", "results/clean/funnel.json"):
        (bad / out).unlink()
    r = run(["python", "-m", "pipeline.clean"], cwd=bad, check=False)
    assert r.returncode == 2
    assert "data/raw/trips.parquet" in r.stderr and "truncated" in r.stderr and "Traceback" not in r.stderr
    assert not (bad / "data/clean/trips.parquet").exists() and not (bad / "results/clean/funnel.json").exists()
    # A zone file without the borough's zones.
    params = (bad / "params.yaml").read_text().replace("borough: Manhattan", "borough: Atlantis")
    (bad / "params.yaml").write_text(params)
    r = run(["python", "-m", "pipeline.zones"], cwd=bad, check=False)
    assert r.returncode == 2 and "no zones in borough 'Atlantis'" in r.stderr


@requires_chromium
def test_fits_report_renders_offline(ws, tmp_path):
    report = inspect_report(ws / "reports/fits.html", tmp_path / "fits.png")
    assert report["requests"] == [], "the report fetched something"
    assert report["errors"] == []
    assert report["images"] and all(i["ok"] and i["w"] > 100 for i in report["images"])
    assert len(report["svgs"]) >= 8 and all(s["w"] > 100 and s["marks"] > 10 for s in report["svgs"])
    assert (tmp_path / "fits.png").stat().st_size > 50_000
