"""Real small months end to end: the data half (download ... report_fits) on the 10,000-trip samples of 2019.

Every monthly sample in ../shared/data/real runs with ``data.source: local`` and the default params
otherwise (the default ``clean.holiday_cutoff``, 22 December 2019, keeps all of these months):

* February to November go through every stage. Such a month has too few trips per zone for the
  goodness-of-fit tests: every zone is flagged ``too_few_arrivals``, and the fits report must say
  so instead of failing.
* January predates the congestion surcharge (charged from 1 February 2019), so every row fails
  ``clean.congestion_surcharge``: ``clean`` stops with a one-line error naming that rule, and still
  writes the funnel that shows it.

The months share one workspace and one run of ``zones``: its inputs (the shapefile and the lookup,
copied by ``download`` byte for byte) and its params are the same every month, and each month checks
that its ``data/raw`` copies have the checksums zones was run on. Everything else is removed before
each month, so no month can pass on another month's outputs.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from tests.helpers import requires_real
from tests.realdata import LOOKUP, ge_sample_csv, ge_sample_parquet, shapefile_zip
from tests.workspace import make_workspace, run

pytestmark = [pytest.mark.slow, pytest.mark.realdata, requires_real]

SAMPLE_MONTHS = range(1, 12)  # the samples in ../shared/data/real: January to November 2019 (no December)
PASSING_MONTHS = range(2, 12)
SURCHARGE_FREE_MONTH = 1  # January 2019: the congestion surcharge starts on 1 February 2019
BEFORE_ZONES = ("pipeline.download", "pipeline.clean")
AFTER_ZONES = ("pipeline.fit", "pipeline.demand", "reports.report_fits")
ZONE_OUTPUTS = ("data/zones", "results/zones")
MONTH_OUTPUTS = ("data/raw", "data/clean", "results/clean", "results/fit", "data/model", "data/model_alt",
                 "reports/fits.html")
ZONE_INPUTS = ("taxi_zones.zip", "taxi_zone_lookup.csv")


class Months:
    """A workspace in which one month at a time runs; ``zones`` has run once, on ``zone_inputs``."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.root = make_workspace(tmp / "ws")
        self.zones_zip = shapefile_zip(tmp / "zones.zip")
        self.start(PASSING_MONTHS[0])
        self.stage("pipeline.download")
        self.stage("pipeline.zones")
        self.zone_inputs = self.raw_checksums()

    def start(self, month: int) -> None:
        """Point params.yaml at ``month``'s sample and remove the previous month's outputs."""
        for rel in MONTH_OUTPUTS:
            path = self.root / rel
            if path.is_dir():
                shutil.rmtree(path)
            path.unlink(missing_ok=True)
        raw = yaml.safe_load((self.root / "params.yaml").read_text())
        raw["data"].update(source="local", year=2019, month=month, local={
            "trips": str(ge_sample_parquet(self.tmp / f"trips_{month:02d}.parquet", month)),
            "zones": str(self.zones_zip), "lookup": str(LOOKUP)})
        (self.root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))

    def stage(self, module: str, ok: bool = True):
        r = run(["python", "-m", module], cwd=self.root, check=False)
        assert "Traceback" not in r.stderr, f"{module}: {r.stderr[-2000:]}"
        if ok:
            assert r.returncode == 0, f"{module}: {r.stderr[-2000:]}"
        return r

    def raw_checksums(self) -> dict[str, str]:
        manifest = json.loads((self.root / "data/raw/manifest.json").read_text())
        return {f["name"]: f["sha256"] for f in manifest["files"] if f["name"] in ZONE_INPUTS}

    def json(self, rel: str) -> dict:
        return json.loads((self.root / rel).read_text())


@pytest.fixture(scope="module")
def months(tmp_path_factory) -> Months:
    return Months(tmp_path_factory.mktemp("months"))


def test_the_samples_are_january_to_november():
    """The months below are every sample there is; a new one would need its expectation here."""
    present = sorted(ge_sample_csv(1).parent.glob("yellow_tripdata_sample_2019-*.csv"))
    assert present == [ge_sample_csv(m) for m in SAMPLE_MONTHS]


@pytest.mark.parametrize("month", PASSING_MONTHS)
def test_a_real_sample_month_runs_through_the_data_half(months, month):
    months.start(month)
    for module in BEFORE_ZONES:
        months.stage(module)
    assert months.raw_checksums() == months.zone_inputs  # zones' outputs are this month's too
    for module in AFTER_ZONES:
        months.stage(module)
    root = months.root
    funnel = months.json("results/clean/funnel.json")
    steps = {s["name"]: s["rows"] for s in funnel["steps"]}
    assert funnel["month"] == f"2019-{month:02d}" and steps["before_holiday"] == steps["clean"] > 0
    fits = (root / "results/fit/zones.csv").read_text().splitlines()
    assert len(fits) > 20 and all(line.endswith("too_few_arrivals") for line in fits[1:])
    model = months.json("data/model/model.json")
    assert model["trips_between_zones"] > 0 and len(model["zones"]) == 20
    assert "too small to test" in (root / "reports/fits.html").read_text()


def test_january_stops_in_clean_naming_the_congestion_surcharge(months):
    months.start(SURCHARGE_FREE_MONTH)
    months.stage("pipeline.download")
    r = months.stage("pipeline.clean", ok=False)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: data.local.trips (") and "no rows left after step 'clean'" in lines[0]
    assert ("every row fails clean.congestion_surcharge (expected congestion_surcharge in [2.5], found "
            in lines[0])
    funnel = months.json("results/clean/funnel.json")
    assert funnel["month"] == "2019-01"
    steps = {s["name"]: s["rows"] for s in funnel["steps"]}
    assert steps["raw"] == 10_000 and steps["manhattan"] > 0 and steps["clean"] == 0
    failed = {r["name"]: r["failed"] for r in funnel["rules"]}
    assert failed["congestion_surcharge"] == steps["manhattan"]
    assert not (months.root / "data/clean/trips.parquet").exists()  # no modelling set of no rows


REPLAY_MONTH = 6  # June 2019: ten fitted and ten held-out weekdays, none of them empty


def test_a_real_month_replays_its_held_out_days_through_every_benchmark(months):
    """``eval.arrivals: replay`` on a real month: the recorded trips of its held-out weekdays, exactly
    as recorded, beside the Poisson episodes, with the two rankings."""
    months.start(REPLAY_MONTH)
    for module in (*BEFORE_ZONES, *AFTER_ZONES):
        months.stage(module)
    raw = yaml.safe_load((months.root / "params.yaml").read_text())
    raw["eval"].update(arrivals="replay", episodes=2, policies=["MaxWeight", "Proportional", "BackPressure", "None"])
    raw["ray"]["workers"] = 1
    (months.root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    months.stage("sim.evaluate")
    met = months.json("results/evaluate/metrics.json")
    rep = met["replay"]
    model = months.json("data/model/model.json")
    assert rep["synthetic"] is False and rep["data_source"] == "local"
    assert rep["days"] == model["recorded_trips"]["held_out_days"] and rep["episodes"] == len(rep["days"])
    for fleet, by_policy in rep["fleets"].items():
        assert set(by_policy) == {"MaxWeight", "Proportional", "BackPressure", "None"}
        # every episode lays ten recorded hours end to end: its arrivals are the trips of its days
        per_day = dict(zip(rep["days"], rep["trips_per_day"]))
        expected = sum(sum(per_day[d] for d in days) for days in rep["episode_days"]) / rep["episodes"]
        assert by_policy["None"]["arrivals"] == pytest.approx(expected)
        assert sorted(rep["rankings"][fleet]["avg_wait_min"]["replay"]) == sorted(by_policy)
    assert rep["trip_time"] == "model" and "trip_time_s" not in rep
    # The same passengers riding their recorded trip times: the same arrivals and the miles of the
    # same pairs (occupied miles count the pair's distance). The month's sample is too thin for waits.
    raw["eval"]["replay_trip_time"] = "recorded"
    (months.root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    months.stage("sim.evaluate")
    own = months.json("results/evaluate/metrics.json")["replay"]
    assert own["trip_time"] == "recorded" and own["days"] == rep["days"]
    ride = own["trip_time_s"]
    assert ride["recorded_mean"] > 0 and ride["model_mean"] > 0 and ride["recorded_mean"] != ride["model_mean"]
    for fleet, by_policy in own["fleets"].items():
        none, none0 = by_policy["None"], rep["fleets"][fleet]["None"]
        assert none["arrivals"] == none0["arrivals"] and none["occupied_miles"] == none0["occupied_miles"]
