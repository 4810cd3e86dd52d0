"""End to end: variants of the pipeline, each in a workspace of its own, on small settings: hourly time
bins over the morning rise, and the HVFHV sample city on the request clock.

Apart from tests/e2e/test_pipeline.py, whose tests share one reproduced workspace, so that the suite's
workers (pytest-xdist, one file each) run these beside it.
"""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest

from tests.e2e.test_pipeline import SMALL, undeclared_reads
from tests.workspace import audit_env, dvc, make_workspace

pytestmark = pytest.mark.slow


def test_hourly_bins_run_through_the_pipeline(tmp_path_factory):
    """demand.bins hourly over the morning rise, 06:00 to 10:00: clean keeps the span, fit tests every
    zone and bin, demand writes one rate matrix per bin and their mean, and the fits report shows the
    day; PPO trains and every policy is evaluated over the 4-hour episode, with waits per bin of
    arrival. (Four bins run every multi-bin path; the whole 16-hour day took 2.5 min of the suite.)"""
    from common.contracts import demand_model

    day = {"demand.bins": "06:00..10:00/60m", "sim.horizon_s": 4 * 3600, "ppo.seeds": 1,
           "ppo.sweep.alphas": [10.0]}
    root = make_workspace(tmp_path_factory.mktemp("hourly"), {**SMALL, **day})
    dvc("repro", cwd=root)
    funnel = json.loads((root / "results/clean/funnel.json").read_text())
    assert funnel["window"] == ["06:00", "10:00"] and len(funnel["bins"]) == 4
    bins = pl.read_csv(root / "results/fit/bins.csv")
    assert bins.height == 64 * 4 and bins["start"].unique().len() == 4
    model = demand_model.read(root / "data/model")
    assert model.n_bins == 4 and model.span_s == 4 * 3600 and model.bins[0] == (6 * 3600, 7 * 3600)
    np.testing.assert_allclose(model.rate, demand_model.mean_rate(model.bins, model.bin_rates), rtol=1e-12)
    assert len(model.info["expected_arrivals_per_bin"]) == 4
    assert demand_model.read_recorded(root / "data/model").window_s == 4 * 3600
    html = (root / "reports/fits.html").read_text()
    assert "Time bins: the day's demand and per-bin fits" in html and "hour-of-day profile measured" in html
    met = json.loads((root / "results/evaluate/metrics.json").read_text())
    assert met["settings"]["horizon_s"] == 4 * 3600 and len(met["settings"]["model"]["bins_fluid_bound"]["bins"]) == 4
    for fleet in met["fleets"].values():
        for name in ("PPO", "MaxWeight", "None"):
            by_bin = fleet[name]["by_bin"]
            assert len(by_bin["avg_wait_min"]) == 4, name
            # every passenger arrives in one bin: the bins' arrivals add up to the episode's
            assert sum(by_bin["arrivals"]) == pytest.approx(fleet[name]["arrivals"]), name
    settings = json.loads(next((root / "models/ppo").glob("fleet_*/seed_0/summary.json")).read_text())
    assert settings["state"]["decisions"] == 2 * 2 * 144  # smoke: 2 iterations of 2 episodes of 144 decisions
    assert "up to date" in dvc("status", cwd=root).stdout


def test_the_hvfhv_sample_city_on_the_request_clock_runs_through_the_pipeline(tmp_path_factory):
    """data.service fhvhv on the sample city, demand.arrival_time request, small settings: every stage under
    dvc repro (each reading only its declared deps), model.json naming the service and the clock, the fits
    report's wait-to-pickup section, the results report; about a minute (no Ray: ray.workers 1)."""
    hvfhv = {"data.service": "fhvhv", "demand.arrival_time": "request", "data.sample_rows_fhvhv": 30_000,
             "ppo.profile": "smoke", "ppo.seeds": 1, "eval.episodes": 1, "ppo.sweep.alphas": [10.0],
             "sim.horizon_s": 3600, "eval.policies": ["PPO", "MaxWeight", "None"], "ray.workers": 1}
    root = make_workspace(tmp_path_factory.mktemp("hvfhv"), hvfhv)
    log = root.parent / "hvfhv_reads.log"
    dvc("repro", cwd=root, extra_env=audit_env(root, log))
    problems = undeclared_reads(root, log)  # a training run's work area counts as its own (temp_prefixes)
    assert not problems, "\n".join(problems)
    manifest = json.loads((root / "data/raw/manifest.json").read_text())
    assert manifest["service"] == "fhvhv" and manifest["generator"]["edition"] == "fhvhv"
    model = json.loads((root / "data/model/model.json").read_text())
    assert (model["service"], model["arrival_time"], model["layouts"]) == ("fhvhv", "request", {"2019-12": "24-column"})
    assert json.loads((root / "results/clean/waits.json").read_text())["available"] is True
    settings = json.loads((root / "results/evaluate/metrics.json").read_text())["settings"]["model"]
    assert (settings["service"], settings["arrival_time"]) == ("fhvhv", "request")
    fits = (root / "reports/fits.html").read_text()
    assert "High Volume FHV" in fits and '<h2 id="waits">' in fits and "synthetic" in fits
    assert (root / "reports/results.html").stat().st_size > 10_000
    # the companies' own waits beside the simulated ones: the model zones' mean of waits.json, every policy
    results = (root / "reports/results.html").read_text()
    section = results[results.index('<h2 id="observed">'):]
    assert '<a href="#observed">' in results and "these observed waits are synthetic" in section
    met = json.loads((root / "results/evaluate/metrics.json").read_text())
    zones = {z["LocationID"]: z for z in json.loads((root / "results/clean/waits.json").read_text())["zones"]}
    model = [zones[z] for z in met["settings"]["zones"] if z in zones and zones[z]["waits"]]
    mean_min = sum(z["mean_s"] * z["waits"] for z in model) / sum(z["waits"] for z in model) / 60
    assert f"<b>{mean_min:,.2f} min</b> on average from request" in section
    for fleet, fm in met["fleets"].items():
        assert f"fleet {fleet}: policy" in section
        for name, m in fm.items():
            assert f"{m['avg_wait_min'] / mean_min:,.2f}×" in section, name
    assert "up to date" in dvc("status", cwd=root).stdout
