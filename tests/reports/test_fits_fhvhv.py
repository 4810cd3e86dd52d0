"""The fits report on the High Volume FHV records: the sample city's HVFHV edition on the request clock, small
settings, every data stage then the report as their commands run; the service, the clock, the synthetic note
and the wait-to-pickup section shown; a bad waits file one line."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from tests.workspace import make_workspace, run

ROWS = 30_000
STAGES = ("pipeline.download", "pipeline.clean", "pipeline.zones", "pipeline.fit", "pipeline.demand",
          "reports.report_fits")


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = make_workspace(tmp_path_factory.mktemp("fits_fhvhv"), {
        "data.service": "fhvhv", "demand.arrival_time": "request", "data.sample_rows_fhvhv": ROWS})
    for stage in STAGES:
        run(["python", "-m", stage], cwd=root)
    return root


def text(html: str) -> str:
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", "", re.sub(r"<svg.*?</svg>", "", html, flags=re.S)))


def test_the_report_names_the_service_the_clock_and_the_synthetic_month(ws):
    html = (ws / "reports/fits.html").read_text()
    t = text(html)
    assert "<h1>Demand model fits: NYC TLC High Volume FHV (Uber, Lyft, Via, Juno) trips</h1>" in html
    assert "requests 08:00–09:00" in t and "Arrival clock: request" in t and "2019-12: 24-column layout" in t
    assert "sample city's High Volume FHV edition: a synthetic 24-column month" in t
    assert "NYC TLC yellow" not in html and "request in the time window" in t


def test_the_wait_to_pickup_section_shows_the_network_zones(ws):
    html = (ws / "reports/fits.html").read_text()
    doc = json.loads((ws / "results/clean/waits.json").read_text())
    assert doc["available"] is True
    section = html[html.index('<h2 id="waits">'):html.index('<h2 id="qq">')]
    assert '<a href="#waits">Wait to pickup</a>' in html and section.count("<svg") == 1
    network = 64
    rows = re.findall(r"<tr><td>(\d+)</td>", section)
    assert 40 <= len(rows) <= network  # the network zones with a trip in the modelling set
    by_zone = {z["LocationID"]: z for z in doc["zones"]}
    z236 = by_zone[236]
    assert f"<td>{z236['quantiles_s'][2]:,.1f}</td>" in section  # its median, as the table shows it
    t = text(section)
    assert "min over the network" in t and "over the model's 20 zones" in t
    assert "On the sample city these waits are synthetic" in t


def test_a_bad_waits_file_is_one_line(ws, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(ws, bad, ignore=shutil.ignore_patterns(".git"))
    (bad / "results/clean/waits.json").write_text(json.dumps({"available": True, "zones": []}))
    r = run(["python", "-m", "reports.report_fits"], cwd=bad, check=False)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "results/clean/waits.json: quantiles None" in r.stderr
