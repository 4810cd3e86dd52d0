"""Demand stage: hand-computed rates, matrices, travel times, and the written model."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json

import numpy as np
import polars as pl
import pytest

from common.contracts import demand_model
from common.contracts.demand_model import DemandModel
from common.errors import UserError
from common.io import read_matrix_csv
from pipeline.demand import build
from pipeline.geo import haversine_miles
from tests import params as P

DAYS = [f"2019-12-{d:02d}" for d in (2, 3, 4)]


def trips(od_times: list[tuple[int, int, int]]) -> pl.DataFrame:
    t0 = dt.datetime(2019, 12, 2, 8)
    return pl.DataFrame(
        [{"pickup": t0, "PULocationID": o, "DOLocationID": d, "trip_time_s": s} for o, d, s in od_times],
        schema={"pickup": pl.Datetime("us"), "PULocationID": pl.Int32, "DOLocationID": pl.Int32, "trip_time_s": pl.Int32},
    )


ZONES = pl.DataFrame(
    {"LocationID": [100, 48, 236, 4], "zone": ["a", "b", "c", "d"],
     "lat": [40.7536, 40.7622, 40.7806, 40.72], "lon": [-73.9886, -73.9898, -73.9575, -73.98],
     "in_network": [True] * 4}
)
SELECTION = {"zones": [236, 48, 100], "pickups": [9, 5, 4], "days": DAYS, "window": ["08:00", "09:00"], "window_s": 3600}


def test_rates_interarrival_and_trip_times():
    od = [(236, 48, 600)] * 6 + [(236, 48, 900)] * 3 + [(48, 100, 300)] + [(236, 236, 120)] * 4 + [(236, 4, 500)]
    m = build(trips(od), ZONES, SELECTION, P.section("model", distance="haversine"))
    assert list(m.zone_ids) == [48, 100, 236]
    i48, i100, i236 = 0, 1, 2
    exposure = 3 * 3600
    assert m.rate[i236, i48] == pytest.approx(9 / exposure)
    assert demand_model.mean_interarrival(m.rate)[i236, i48] == pytest.approx(exposure / 9)
    assert demand_model.mean_interarrival(m.rate)[i100, i48] == np.inf
    assert m.rate[i236, i236] == 0 and m.info["intrazonal_trips_dropped"] == 4
    assert m.mean_trip_time[i236, i48] == pytest.approx(700.0)
    assert np.isnan(m.mean_trip_time[i100, i236])
    assert m.info["trips_between_zones"] == 10  # the trip to zone 4 is outside the model
    assert m.info["od_pairs_without_trips"] == 4
    assert m.info["expected_arrivals_per_10h"] == pytest.approx(10 / exposure * 36000, abs=0.1)
    d = haversine_miles(40.7806, -73.9575, 40.7622, -73.9898)
    assert m.distance[i236, i48] == pytest.approx(d)
    assert m.travel_time[i236, i48] == round(d / 10 * 3600)
    assert np.diag(m.travel_time).tolist() == [0, 0, 0]


def test_observed_travel_time_with_fallback_and_minimum_second():
    od = [(236, 48, 700), (48, 100, 0)]
    m = build(trips(od), ZONES, SELECTION, P.section("model", distance="haversine", travel_time="observed"))
    assert m.travel_time[2, 0] == 700
    assert m.travel_time[0, 1] == 1  # observed 0 s is lifted to one second
    assert m.info["travel_time_fallback_pairs"] == 4
    d = haversine_miles(40.7536, -73.9886, 40.7806, -73.9575)
    assert m.travel_time[1, 2] == round(d / 10 * 3600)


def test_paper_distance_option_differs():
    m_h = build(trips([(236, 48, 600)]), ZONES, SELECTION, P.section("model", distance="haversine"))
    m_p = build(trips([(236, 48, 600)]), ZONES, SELECTION, P.section("model", distance="paper"))
    assert m_p.info["distance"] == "paper"
    assert not np.allclose(m_h.distance, m_p.distance)


def test_written_model_round_trips(tmp_path):
    m = build(trips([(236, 48, 600)] * 3), ZONES, SELECTION, P.section("model"))
    demand_model.write(dataclasses.replace(m, info={"source": "test", **m.info}), tmp_path)
    ids, rate = read_matrix_csv(tmp_path / "arrival_rate_per_s.csv")
    assert ids == [48, 100, 236] and rate[2, 0] == pytest.approx(3 / 10800, rel=1e-8)
    _, inter = read_matrix_csv(tmp_path / "mean_interarrival_s.csv")
    assert inter[0, 1] == np.inf
    _, mean_trip = read_matrix_csv(tmp_path / "mean_trip_time_s.csv")
    assert np.isnan(mean_trip[0, 1])
    info = json.loads((tmp_path / "model.json").read_text())
    assert info["source"] == "test" and info["zones"] == [48, 100, 236]
    z = pl.read_csv(tmp_path / "zones.csv")
    assert z.columns == ["LocationID", "name", "lat", "lon", "pickups"]
    assert z["pickups"].to_list() == [5, 4, 9]
    back = demand_model.read(tmp_path)
    assert back.zone_ids == (48, 100, 236) and back.names == ("b", "a", "c")
    np.testing.assert_array_equal(back.travel_time, m.travel_time)
    assert info["schema_version"] == demand_model.SCHEMA_VERSION


def _binned_model(n_bins: int) -> DemandModel:
    """A 3-zone model with ``n_bins`` hourly bins from 06:00 (rates differ per bin)."""
    base = (np.ones((3, 3)) - np.eye(3)) / 100.0
    bins = tuple((6 * 3600 + k * 3600, 7 * 3600 + k * 3600) for k in range(n_bins))
    bin_rates = np.stack([base * (k + 1) for k in range(n_bins)]) if n_bins > 1 else None
    rate = demand_model.mean_rate(bins, bin_rates) if n_bins > 1 else base
    d = (np.ones((3, 3)) - np.eye(3)) * 1.5
    return DemandModel(zone_ids=(1, 2, 3), names=("a", "b", "c"), lat=np.zeros(3), lon=np.zeros(3),
                       pickups=np.ones(3, dtype=np.int64), rate=rate, distance=d,
                       travel_time=np.rint(d * 360).astype(np.int64), speed_mph=10.0, bins=bins, bin_rates=bin_rates)


def test_time_bins_round_trip(tmp_path):
    model = _binned_model(3)
    demand_model.write(model, tmp_path / "m")
    meta = json.loads((tmp_path / "m" / demand_model.MODEL_FILE).read_text())
    assert meta["bins"] == [{"start": "06:00:00", "end": "07:00:00", "file": "arrival_rate_per_s_bin00.csv"},
                            {"start": "07:00:00", "end": "08:00:00", "file": "arrival_rate_per_s_bin01.csv"},
                            {"start": "08:00:00", "end": "09:00:00", "file": "arrival_rate_per_s_bin02.csv"}]
    back = demand_model.read(tmp_path / "m")
    assert back.bins == model.bins and back.n_bins == 3 and back.span_s == 3 * 3600
    np.testing.assert_array_equal(back.rates, model.bin_rates)
    np.testing.assert_array_equal(back.bin_offsets_s, [0, 3600, 7200])
    # hand-computed: equal lengths, rates 1x, 2x, 3x the base: the mean is 2x the base
    np.testing.assert_allclose(back.rate, model.bin_rates[1], rtol=1e-15)
    # a one-bin model written over it leaves no bin matrix behind
    demand_model.write(_binned_model(1), tmp_path / "m")
    assert not list((tmp_path / "m").glob("arrival_rate_per_s_bin*"))
    one = demand_model.read(tmp_path / "m")
    assert one.bins == ((6 * 3600, 7 * 3600),) and one.span_s is None and one.rates.shape == (1, 3, 3)


@pytest.mark.parametrize("change, message", [
    (lambda m: dataclasses.replace(m, bins=((0, 10), (20, 30), (30, 40))), "bin 1 starts at 00:00:20, not where bin 0 ends"),
    (lambda m: dataclasses.replace(m, bin_rates=m.bin_rates[:2]), r"bin_rates has shape \(2, 3, 3\)"),
    (lambda m: dataclasses.replace(m, rate=m.rate * 2), "length-weighted mean rate"),
    (lambda m: dataclasses.replace(m, bin_rates=None), "no rate matrix per bin"),
])
def test_time_bins_are_validated(change, message):
    with pytest.raises(UserError, match=message):
        change(_binned_model(3)).validate()


def test_bins_entry_is_read_with_one_line_errors(tmp_path):
    demand_model.write(_binned_model(2), tmp_path / "m")
    path = tmp_path / "m" / demand_model.MODEL_FILE
    meta = json.loads(path.read_text())
    for bad, message in ((dict(meta, bins=[{"start": "25:00", "end": "26:00"}]), r"bins'\[0\].start: expected a time of day"),
                         (dict(meta, bins=[{**meta["bins"][0], "file": "x.csv"}, meta["bins"][1]]), r"\[0\].file must be"),
                         ({k: v for k, v in meta.items() if k != "bins"}, "'bins' must be a list")):
        path.write_text(json.dumps(bad))
        with pytest.raises(UserError, match=message):
            demand_model.read(tmp_path / "m")
