"""Time bins (demand.bins), the data half: params, clean's span, fit's per-bin tests, demand's per-bin rates."""

from __future__ import annotations

import datetime as dt
import json

import numpy as np
import polars as pl
import pytest

import config
from common.contracts import demand_model
from common.errors import UserError
from pipeline import fit
from pipeline.clean import run
from pipeline.demand import build, recorded_trips
from pipeline.fit import (
    constancy_flags, fit_bins, fit_zones, half_ratio, minute_counts, minute_exposure, trend_test,
    within_day_dispersion,
)
from pipeline.schema import CleanView, DemandParams
from tests import params as P
from tests.pipeline.test_fit import DAYS, poisson_trips, zones_table
from tests.tlcfixtures import trip, write_lookup, write_trips

HOURLY = "06:00..22:00/60m"  # the README's override


def with_bins(value) -> dict:
    return P.raw({"demand.bins": value})


# ----------------------------------------------------------------------------- params
def test_default_is_the_papers_one_bin():
    d = P.view(config.Params).demand
    assert P.view(CleanView).demand == d  # the clean stage reads the same bins
    assert d.bins == [["08:00", "09:00"]] and d.span == ["08:00", "09:00"] and d.bin_seconds == ((28800, 32400),)


def test_a_whole_day_in_15_minute_bins_is_the_most_accepted():
    assert len(P.view(config.Params, {"demand.bins": "00:00..24:00/15m"}).demand.bins) == 96


def test_the_shorthand_gives_hourly_bins():
    d = config.validate(with_bins(HOURLY)).demand
    assert len(d.bins) == 16 and d.bins[0] == ["06:00", "07:00"] and d.bins[-1] == ["21:00", "22:00"]
    assert d.span == ["06:00", "22:00"] and d.bin_seconds[1] == (7 * 3600, 8 * 3600)
    assert config.validate(with_bins("00:00..24:00/90m")).demand.bins[-1] == ["22:30", "24:00"]
    # a list written out is the same as its shorthand
    assert config.validate(with_bins(d.bins)).demand == d


@pytest.mark.parametrize("value, message", [
    ([["08:00", "09:00"], ["09:30", "10:00"]], "bin 1 starts at 09:30, not where bin 0 ends"),
    ([["08:00", "09:00"], ["08:30", "10:00"]], "bin 1 starts at 08:30, not where bin 0 ends"),
    ([["09:00", "08:00"]], "bin 0 09:00-08:00 ends before it starts"),
    ([["08:00", "08:00:59"]], "59 s long; each bin must end at least one minute after it starts"),
    ([["23:00", "24:30"]], "expected a time of day HH:MM"),
    ([["8 am", "9 am"]], "expected a time of day HH:MM"),
    ([["08:00", 1320]], "got the number 1320 \\(quote times in YAML\\)"),
    ([["08:00"]], "bin 0: expected \\[start, end\\]"),
    ([], "expected a non-empty list"),
    ("06:00..22:00/45m", "the step of 45 minutes must be at least 1 and divide the 960 minutes"),
    ("06:00..22:00/0m", "the step of 0 minutes must be at least 1"),
    ("06:00..22:00", "expected a list of \\[start, end\\] times or"),
    ("22:00..06:00/60m", "ends before it starts"),
    ("00:00..24:00/1m", "1440 bins; at most 96 \\(a day in 15-minute bins\\): each bin is fitted and written as "
                        "its own rate matrix, and finer bins leave too few pickups per zone to fit"),
])
def test_bad_bins_are_one_line_errors_naming_the_key(value, message):
    for model in (config.Params, CleanView):  # the whole file's check, and the clean stage's view
        with pytest.raises(UserError, match=f"'demand.bins': .*{message}") as ei:
            P.view(model, {"demand.bins": value})
        assert "\n" not in str(ei.value)


# ------------------------------------------------------------------------------ clean
def test_clean_keeps_the_span_of_the_bins(tmp_path):
    def at(h, m, s=0):
        t = dt.datetime(2019, 12, 2, h, m, s)
        return trip(tpep_pickup_datetime=t, tpep_dropoff_datetime=t + dt.timedelta(minutes=10))

    rows = [at(5, 59, 59), at(6, 0), at(8, 15), at(21, 59, 59), at(22, 0), at(23, 59, 59)]
    trips, lookup = write_trips(tmp_path / "t.parquet", rows), write_lookup(tmp_path / "l.csv")
    hourly = DemandParams(bins=HOURLY, arrival_time="pickup")
    kept, funnel, _ = run(P.section("clean"), "Manhattan", trips, lookup, 2019, 12, demand=hourly)
    assert funnel["steps"][1] == {"name": "window", "rows": 3}  # 06:00, 08:15, 21:59:59
    assert funnel["window"] == ["06:00", "22:00"] and funnel["bins"] == hourly.bins
    assert kept["pickup"].dt.hour().to_list() == [6, 8, 21]
    # the end of the day: 24:00 keeps the last second
    _, late, _ = run(P.section("clean"), "Manhattan", trips, lookup, 2019, 12,
                     demand=DemandParams(bins=[["21:00", "23:00"], ["23:00", "24:00"]], arrival_time="pickup"))
    assert late["steps"][1]["rows"] == 3
    # one bin: the window alone, and the funnel has no bins (as before there were bins)
    _, one, _ = run(P.section("clean"), "Manhattan", trips, lookup, 2019, 12)
    assert one["steps"][1]["rows"] == 1 and one["window"] == ["08:00", "09:00"] and "bins" not in one


# -------------------------------------------------------------------------------- fit
def test_constancy_statistics_known_answers():
    # one day, a 2-minute bin: per-minute counts [0, 2]; minute middles 30 s and 90 s
    counts, exposure = np.array([[0, 2]]), minute_exposure(120)
    out = trend_test(counts, exposure)
    # U = 30 (0 - 1) + 90 (2 - 1) = 60, I = 1 (30 - 60)^2 + 1 (90 - 60)^2 = 1800: z = sqrt(2)
    assert out["trend_z"] == pytest.approx(np.sqrt(2)) and out["trend_pvalue"] == pytest.approx(0.157299, abs=1e-6)
    # two days [2, 0] and [1, 1]: Pearson (1 + 1) / 1 + 0 = 2 on 2 degrees of freedom, p = e^-1
    out = within_day_dispersion(np.array([[2, 0], [1, 1]]), exposure)
    assert out["within_day_dispersion"] == pytest.approx(1.0) and out["within_day_pvalue"] == pytest.approx(np.exp(-1))
    assert half_ratio(np.array([5, 30, 70, 100]), 120) == 1.0 and np.isnan(half_ratio(np.array([70]), 120))
    # a part-minute joins the last minute, with its exposure
    assert minute_exposure(150).tolist() == [60.0, 90.0]
    assert minute_counts(np.array([0, 61, 149]), np.array([0, 0, 1]), 2, 150).tolist() == [[1, 1], [0, 1]]


def test_the_score_test_agrees_with_the_poisson_glm_wald_test():
    import statsmodels.api as sm

    rng = np.random.default_rng(3)
    x = np.arange(60) * 60.0 + 30
    y = rng.poisson(5.0 * (1 + 0.3 * x / 3600))
    z = trend_test(y[None, :], minute_exposure(3600))["trend_z"]
    glm = sm.GLM(y, sm.add_constant(x), family=sm.families.Poisson()).fit()
    assert z == pytest.approx(glm.tvalues[1], rel=0.05)


def test_holm_over_every_constancy_test_of_the_run():
    table = pl.DataFrame({"flag": ["ok", "ok", "too_few_arrivals"], "within_day_pvalue": [0.001, 0.004, None],
                          "trend_pvalue": [0.02, 0.5, None]}, schema_overrides={"within_day_pvalue": pl.Float64,
                                                                               "trend_pvalue": pl.Float64})
    out = constancy_flags(table)
    # four tests: 0.001 x 4, 0.004 x 3, 0.02 x 2, 0.5 x 1
    assert out["within_day_p_holm"].to_list()[:2] == pytest.approx([0.004, 0.012])
    assert out["trend_p_holm"].to_list()[:2] == pytest.approx([0.04, 0.5])
    assert out["flag"].to_list() == ["overdispersed", "ok", "too_few_arrivals"]
    assert out["trend_p_holm"][2] is None


def shaped_trips(zone: int, per_hour: float, seconds, seed: int) -> pl.DataFrame:
    """Pickups from 08:00 on every day of DAYS: Poisson(per_hour) a day, at times drawn by ``seconds(rng, n)``."""
    rng = np.random.default_rng(seed)
    rows = []
    for day in DAYS:
        for s in np.sort(seconds(rng, rng.poisson(per_hour))):
            rows.append({"pickup": dt.datetime.combine(day, dt.time(8)) + dt.timedelta(seconds=int(s)),
                         "PULocationID": zone, "DOLocationID": 236, "date": day})
    return pl.DataFrame(rows)


def test_per_bin_fits_flag_a_trend_and_a_rate_that_moves_but_not_a_constant_rate():
    trips = pl.concat([
        shaped_trips(236, 400, lambda rng, n: rng.integers(0, 3600, n), 0),  # constant
        # rising through the first half hour from 0 (density 2x / W on x in [0, W)), flat after it
        shaped_trips(237, 400, lambda rng, n: np.where(rng.random(n) < 0.5, 1800 * np.sqrt(rng.random(n)),
                                                       rng.integers(1800, 3600, n)), 1),
        # only in the middle ten minutes of the first half hour: no trend, but not constant
        shaped_trips(161, 400, lambda rng, n: np.where(rng.random(n) < 0.5, rng.integers(600, 1200, n),
                                                       rng.integers(1800, 3600, n)), 2),
    ])
    zones = zones_table([236, 237, 161])
    p = P.section("fit", top_zones=3)
    table, *_ = fit_zones(trips, zones, p, seed=0, window=["08:00", "09:00"])
    bins = fit_bins(trips, table, DAYS, p, 0, [["08:00", "08:30"], ["08:30", "09:00"]])
    assert bins.height == 6 and bins.columns == list(fit.BIN_COLUMNS)
    flag = {(z, b): f for z, b, f in bins.select("LocationID", "bin", "flag").iter_rows()}
    # a ramp that strong also spreads the minutes' counts: both tests reject it
    assert flag == {(236, 0): "ok", (236, 1): "ok", (237, 0): "overdispersed+trend", (237, 1): "ok",
                    (161, 0): "overdispersed", (161, 1): "ok"}
    row = bins.filter((pl.col("LocationID") == 237) & (pl.col("bin") == 0)).row(0, named=True)
    assert row["trend_ratio"] == pytest.approx(3.0, rel=0.15) and row["trend_z"] > 5  # F(1/2) = 1/4 of a ramp from 0
    assert row["rate_per_hour"] == pytest.approx(row["pickups"] / (15 * 0.5))
    assert bins.filter(pl.col("LocationID") == 236)["rate_per_hour"].to_list() == pytest.approx([400, 400], rel=0.05)


def test_one_bin_gives_the_zone_tables_fits():
    trips = poisson_trips({236: 300, 237: 120, 211: 2})
    p = P.section("fit", top_zones=2)
    table, *_ = fit_zones(trips, zones_table([236, 237, 211]), p, seed=0, window=["08:00", "09:00"])
    bins = fit_bins(trips, table, DAYS, p, 0, [["08:00", "09:00"]])
    same = ["LocationID", "pickups", "n_gaps", "rate_per_hour", "mean_interarrival_s", "ks_stat", "ks_pvalue",
            "ad_stat", "ad_pvalue", "minute_count_mean", "dispersion_index", "dispersion_pvalue", "flag"]
    assert bins.select(same).equals(table.select(same))


def test_the_fit_stage_passes_the_bins_on_and_checks_them_against_the_window(tmp_path, monkeypatch):
    ids = list(range(1, 23))
    trips = poisson_trips({z: 10.0 * z for z in ids}).with_columns(pl.col("PULocationID").cast(pl.Int32))
    for d in ("data/clean", "data/zones", "results/clean"):
        (tmp_path / d).mkdir(parents=True)
    P.write(tmp_path)
    trips.write_parquet(tmp_path / "data/clean/trips.parquet")
    zones_table(ids).write_csv(tmp_path / "data/zones/zones.csv")
    bins = [["08:00", "08:20"], ["08:20", "09:00"]]
    funnel = tmp_path / "results/clean/funnel.json"
    funnel.write_text(json.dumps({"window": ["08:00", "09:00"], "bins": bins}))
    monkeypatch.chdir(tmp_path)
    fit.main()
    sel = json.loads((tmp_path / "results/fit/selected_zones.json").read_text())
    assert sel["bins"] == bins and sel["window"] == ["08:00", "09:00"] and sel["window_s"] == 3600
    assert sel["min_arrivals"] == P.BASE["fit"]["min_arrivals"]  # the report says which zones were not tested
    table = pl.read_csv(tmp_path / "results/fit/bins.csv")
    assert table.height == 22 * 2 and table["start"].to_list()[:2] == ["08:00", "08:20"]
    funnel.write_text(json.dumps({"window": ["07:00", "09:00"], "bins": bins}))
    with pytest.raises(UserError, match="do not span the window"):
        fit.main()


# ----------------------------------------------------------------------------- demand
ZONES = pl.DataFrame({"LocationID": [100, 48, 236], "zone": ["a", "b", "c"], "lat": [40.7536, 40.7622, 40.7806],
                      "lon": [-73.9886, -73.9898, -73.9575], "in_network": [True] * 3})
BINS = [["08:00", "08:20"], ["08:20", "09:00"]]  # 1,200 s and 2,400 s


def od_trips(rows: list[tuple[int, str, int, int]]) -> pl.DataFrame:
    """(day of December, HH:MM:SS, origin, destination) -> clean trips of 300 s."""
    return pl.DataFrame(
        [{"pickup": dt.datetime.combine(dt.date(2019, 12, d), dt.time.fromisoformat(t)), "PULocationID": o,
          "DOLocationID": de, "trip_time_s": 300, "date": dt.date(2019, 12, d)} for d, t, o, de in rows],
        schema={"pickup": pl.Datetime("us"), "PULocationID": pl.Int32, "DOLocationID": pl.Int32,
                "trip_time_s": pl.Int32, "date": pl.Date})


TRIPS = od_trips([(2, "08:00:00", 236, 48), (2, "08:19:59", 236, 48), (3, "08:05:00", 236, 48),
                  (3, "08:20:00", 236, 48), (4, "08:59:59", 48, 100), (4, "08:30:00", 48, 100),
                  (4, "08:40:00", 48, 48)])
SELECTION = {"zones": [236, 48, 100], "pickups": [4, 3, 0], "days": ["2019-12-02", "2019-12-03", "2019-12-04"],
             "window": ["08:00", "09:00"], "window_s": 3600, "bins": BINS}


def test_demand_writes_hand_counted_rates_per_bin_and_their_mean():
    m = build(TRIPS, ZONES, SELECTION, P.section("model"))
    i48, i100, i236 = 0, 1, 2
    assert m.bins == ((28800, 30000), (30000, 32400)) and m.bin_rates.shape == (2, 3, 3)
    # N_236,48(0) = 3 over 3 days of 1,200 s; N(1) = 1 over 3 x 2,400 s; N_48,100(1) = 2; intrazonal dropped
    assert m.bin_rates[0, i236, i48] == pytest.approx(3 / 3600) and m.bin_rates[1, i236, i48] == pytest.approx(1 / 7200)
    assert m.bin_rates[1, i48, i100] == pytest.approx(2 / 7200) and m.bin_rates[0, i48, i100] == 0
    assert np.trace(m.bin_rates[1]) == 0 and m.info["intrazonal_trips_dropped"] == 1
    # the mean weighted by length, 1/3 and 2/3: (3 + 1) trips over 3 days of 3,600 s
    assert m.rate[i236, i48] == pytest.approx(4 / 10800) and m.rate[i48, i100] == pytest.approx(2 / 10800)
    np.testing.assert_array_equal(m.rate, demand_model.mean_rate(m.bins, m.bin_rates))
    assert m.info["trips_per_bin"] == [3, 3] and m.info["expected_arrivals_per_bin"] == [1.0, 1.0]
    assert m.info["window"] == ["08:00", "09:00"] and m.info["window_s"] == 3600


def test_one_bin_is_the_papers_model_with_its_bins_entry():
    one = {k: v for k, v in SELECTION.items() if k != "bins"}
    m = build(TRIPS, ZONES, one, P.section("model"))
    assert m.bins == ((28800, 32400),) and m.bin_rates is None and m.n_bins == 1
    assert m.rate[2, 0] == 4 / 10800 and "trips_per_bin" not in m.info


def test_a_trip_outside_the_bins_is_an_error():
    with pytest.raises(UserError, match="1 trips outside the bins' span 08:00:00-09:00:00"):
        build(pl.concat([TRIPS, od_trips([(2, "09:00:00", 236, 48)])]), ZONES, SELECTION, P.section("model"))


def test_a_multi_bin_model_round_trips_with_its_recorded_trips(tmp_path):
    m = build(TRIPS, ZONES, SELECTION, P.section("model"))
    rec = recorded_trips(TRIPS, SELECTION, fit_days=2)
    assert rec.window_s == 3600 and rec.second.tolist() == [0, 1199, 300, 1200, 1800, 3599]  # from the span's start
    demand_model.write(m.__class__(**{**m.__dict__, "recorded": rec}), tmp_path / "m")
    back = demand_model.read(tmp_path / "m")
    assert back.bins == m.bins and back.span_s == 3600
    np.testing.assert_array_equal(back.bin_rates, m.bin_rates)
    np.testing.assert_array_equal(back.rate, m.rate)
    meta = json.loads((tmp_path / "m" / demand_model.MODEL_FILE).read_text())
    assert [b["start"] for b in meta["bins"]] == ["08:00:00", "08:20:00"]
    assert demand_model.read_recorded(tmp_path / "m").count == 6
