"""Held-out validation (pipeline/holdout.py): intervals, coverage, dispersion, NB, verdicts, the JSON."""

from __future__ import annotations

import datetime as dt
import json
import math

import numpy as np
import polars as pl
import pytest

from common.io import dumps_json
from pipeline import fit, holdout
from pipeline.holdout import (
    NB_BETTER, POISSON_HOLDS, POISSON_MISSES, TOO_FEW, TOO_FEW_DAYS, VERDICTS, daily_counts, poisson_interval,
    split_days, validate,
)
from pipeline.schema import DemandView, FitView
from tests import params as P
from tests.pipeline.test_fit import DAYS, WINDOW, poisson_trips, zones_table


def pmf(k: int, m: float) -> float:
    return math.exp(-m) * m**k / math.factorial(k)


def cdf(k: int, m: float) -> float:
    return sum(pmf(i, m) for i in range(k + 1))


def test_poisson_interval_bounds_by_hand():
    # Mean 10: P(N <= 4) = 0.029 < 0.05 <= P(N <= 5) = 0.067, P(N <= 14) = 0.917 < 0.95 <= P(N <= 15) = 0.951.
    assert cdf(4, 10) < 0.05 <= cdf(5, 10) and cdf(14, 10) < 0.95 <= cdf(15, 10)
    lo, hi = poisson_interval(10.0)
    assert (lo, hi) == (5, 15)
    # Mean 0.5: the interval is [0, 2] and holds e^-0.5 (1 + 0.5 + 0.125) = 98.6%, far above 90%.
    lo, hi = poisson_interval(0.5)
    assert (lo, hi) == (0, 2)
    rec, _ = holdout.assess_zone(np.array([0, 1, 0, 1]), np.array([0, 3]), min_trips=1, label="08:00-09:00")
    assert rec["interval_90"] == [0, 2]
    assert rec["interval_content"] == pytest.approx(math.exp(-0.5) * 1.625, abs=1e-6)
    assert rec["coverage_90"] == 0.5  # 0 inside, 3 outside


def test_split_keeps_date_order():
    fit_days, held = split_days(list(reversed(DAYS)), 10)
    assert fit_days == DAYS[:10] and held == DAYS[10:]
    assert fit_days[-1] == dt.date(2019, 12, 13) and held[0] == dt.date(2019, 12, 16)


def test_coverage_dispersion_and_verdict_on_a_constructed_table():
    # Fit days all 10: mean 10, dispersion 0. Held out: 5 and 15 are the interval's ends (inside),
    # 4 and 16 outside.
    counts = np.array([[10] * 10 + [5, 15, 4, 16, 10]])
    doc = validate(counts, [236], DAYS, fit_days=10, min_trips=50, window=WINDOW, seed=0)
    z = doc["zones"]["236"]
    assert z["interval_90"] == [5, 15] and z["coverage_90"] == 0.6 and z["misses"] == 2
    assert z["dispersion"] == 0.0 and z["dispersion_pvalue"] == 1.0 and z["nb"] is None
    content = cdf(15, 10) - cdf(4, 10)  # 0.922
    assert z["interval_content"] == pytest.approx(content, abs=1e-6)
    # Two misses of five at 7.8% each: P(>= 2) = 1 - q^5 - 5 p q^4 = 0.0515, not below 0.05.
    q = content
    assert z["misses_pvalue"] == pytest.approx(1 - q**5 - 5 * (1 - q) * q**4, abs=1e-6)
    assert z["verdict"] == POISSON_HOLDS
    # A third miss is too many for the interval's content.
    counts3 = np.array([[10] * 10 + [5, 15, 4, 16, 20]])
    assert validate(counts3, [236], DAYS, 10, 50, WINDOW, 0)["zones"]["236"]["verdict"] == POISSON_MISSES
    o = doc["overall"]
    assert o["coverage_90"] == 0.6 and o["zone_days_assessed"] == 5 and o["days_fit"] == 10
    assert o["coverage_90_ci"]["low"] <= 0.6 <= o["coverage_90_ci"]["high"]
    assert [d["coverage_90"] for d in o["by_day"]] == [1.0, 1.0, 0.0, 0.0, 1.0]


def test_dispersion_index_by_hand():
    # Fit days [1, 3] * 5: mean 2, sample variance 10/9 * 1 = 1.111, index 0.556 on 9 degrees of freedom.
    index, p = holdout.dispersion_test(np.array([1, 3] * 5))
    assert index == pytest.approx((10 / 9) / 2)
    assert p == pytest.approx(0.8343, abs=1e-4)  # scipy.stats.chi2.sf(5, 9)
    assert holdout.dispersion_test(np.array([0, 0, 0])) == (None, None)


def test_loglik_per_trip_on_a_tiny_example():
    # Fit [1, 3]: mean 2. Held out [2, 0]: log P(2) + log P(0) = (log 2 - 2) + (-2), over 2 trips.
    doc = validate(np.array([[1, 3, 2, 0]]), [4], DAYS[:4], fit_days=2, min_trips=1, window=WINDOW, seed=0)
    expected = (math.log(2) - 4) / 2
    assert doc["zones"]["4"]["loglik_per_trip"] == pytest.approx(expected, abs=1e-6)
    assert doc["overall"]["loglik_per_trip"] == pytest.approx(expected, abs=1e-6)
    assert doc["zones"]["4"]["interval_90"] == [0, 5]  # P(N <= 4) = 0.947 < 0.95 <= P(N <= 5) = 0.983
    assert doc["overall"]["coverage_90"] == 1.0


def test_overdispersed_counts_get_a_negative_binomial():
    fit_days = [50, 150, 60, 140, 55, 145, 100, 100, 40, 160]
    counts = np.array([fit_days + [40, 170, 100, 45, 155]])
    z = validate(counts, [236], DAYS, 10, 50, WINDOW, 0)["zones"]["236"]
    assert z["dispersion"] > 20 and z["dispersion_pvalue"] < 1e-6
    nb = z["nb"]
    assert nb["method"] == "maximum likelihood" and nb["mean_per_day"] == pytest.approx(100.0, rel=1e-4)
    moments = (np.var(fit_days, ddof=1) - 100) / 100**2  # the method-of-moments alpha, for scale
    assert 0.5 * moments < nb["alpha"] < 1.5 * moments
    assert nb["interval_90"][0] < z["interval_90"][0] and nb["interval_90"][1] > z["interval_90"][1]
    assert z["coverage_90"] == 0.2 and nb["coverage_90"] == 1.0
    assert nb["loglik_per_trip"] > z["loglik_per_trip"] and z["verdict"] == NB_BETTER


def test_daily_counts_fill_zeros_and_keep_the_given_order():
    d = DAYS[:3]
    trips = pl.DataFrame({"PULocationID": [237, 237, 236, 999], "date": [d[0], d[2], d[2], d[1]]},
                         schema={"PULocationID": pl.Int32, "date": pl.Date})
    got = daily_counts(trips, [237, 4, 236], d)
    assert got.tolist() == [[1, 0, 1], [0, 0, 0], [0, 0, 1]]
    assert daily_counts(trips.lazy(), [237, 4, 236], d).tolist() == got.tolist()


def test_a_month_with_too_few_trips_does_not_crash():
    rng = np.random.default_rng(0)
    counts = rng.poisson(0.3, size=(5, 15))
    counts[2] = 0  # a zone without a single pickup
    doc = validate(counts, [4, 12, 13, 24, 41], DAYS, 10, 50, WINDOW, 0)
    assert {z["verdict"] for z in doc["zones"].values()} == {TOO_FEW}
    assert doc["zones"]["13"]["dispersion"] is None and doc["zones"]["13"]["loglik_per_trip"] is None
    o = doc["overall"]
    assert o["coverage_90"] is None and o["loglik_per_trip"] is None and o["zones_assessed"] == 0
    assert o["verdicts"][TOO_FEW] == 5 and o["by_day"] == []
    json.loads(dumps_json(doc))  # no NaN, no numpy type left


def test_a_month_with_no_held_out_day_does_not_crash():
    counts = np.full((2, 8), 100)
    doc = validate(counts, [236, 237], DAYS[:8], 10, 50, WINDOW, 0)
    assert doc["overall"]["days_fit"] == 8 and doc["overall"]["days_held_out"] == 0
    assert {z["verdict"] for z in doc["zones"].values()} == {TOO_FEW_DAYS}
    assert doc["overall"]["coverage_90"] is None
    json.loads(dumps_json(doc))


def test_holdout_json_has_the_issues_schema_and_is_deterministic():
    trips = poisson_trips({236: 300, 237: 120, 161: 120, 211: 2})
    ids = [4, 161, 211, 236, 237]
    doc = holdout.holdout(trips, ids, DAYS, WINDOW, fit_days=10, min_trips=50, seed=0)
    assert set(doc) == {"overall", "zones", "method"}
    o = doc["overall"]
    for key in ("coverage_90", "loglik_per_trip"):
        assert isinstance(o[key], float), key
    for key in ("days_fit", "days_held_out"):
        assert isinstance(o[key], int), key
    assert (o["days_fit"], o["days_held_out"]) == (10, 5) and o["bins"] == ["08:00-09:00"]
    assert o["coverage_90_ci"]["method"].startswith("bootstrap over held-out days")
    assert o["coverage_90_ci_zone_days"]["method"].startswith("Wilson")
    assert list(doc["zones"]) == [str(i) for i in ids]
    for z in doc["zones"].values():
        assert {"coverage_90", "dispersion", "verdict", "bin"} <= set(z) and z["verdict"] in VERDICTS
    assert doc["zones"]["211"]["verdict"] == TOO_FEW and doc["zones"]["4"]["verdict"] == TOO_FEW
    assert o["zones_assessed"] == 3 and sum(o["verdicts"].values()) == 5
    # Poisson data: the pooled coverage is near the intervals' content.
    assert 0.6 <= o["coverage_90"] <= 1.0 and o["interval_content"] >= 0.9
    again = holdout.holdout(trips, ids, DAYS, WINDOW, fit_days=10, min_trips=50, seed=0)
    assert dumps_json(again) == dumps_json(doc)


def test_the_fit_stage_writes_holdout_json_with_its_other_outputs(tmp_path, monkeypatch):
    ids = list(range(1, 23))
    trips = poisson_trips({z: 10.0 * z for z in ids}).with_columns(pl.col("PULocationID").cast(pl.Int32))
    (tmp_path / "data/clean").mkdir(parents=True)
    (tmp_path / "data/zones").mkdir(parents=True)
    (tmp_path / "results/clean").mkdir(parents=True)
    P.write(tmp_path)
    trips.write_parquet(tmp_path / "data/clean/trips.parquet")
    zones_table(ids).write_csv(tmp_path / "data/zones/zones.csv")
    (tmp_path / "results/clean/funnel.json").write_text(json.dumps({"window": WINDOW}))
    monkeypatch.chdir(tmp_path)
    fit.main()
    out = tmp_path / "results/fit"
    assert sorted(p.name for p in out.iterdir()) == [
        "bins.csv", "daily_means.csv", "holdout.json", "qq.csv", "selected_zones.json", "zones.csv"]
    doc = json.loads((out / "holdout.json").read_text())
    assert doc["overall"]["days_fit"] == 10 and len(doc["zones"]) == 22
    selection = json.loads((out / "selected_zones.json").read_text())
    assert selection["min_arrivals"] == P.BASE["fit"]["min_arrivals"]  # the report names the untested zones
    # The other outputs are fit_zones' own, unchanged by the validation.
    table, *_ = fit.fit_zones(trips, zones_table(ids), P.section("fit"), 0, WINDOW)
    table.write_csv(tmp_path / "direct.csv", float_precision=6)
    assert (out / "zones.csv").read_bytes() == (tmp_path / "direct.csv").read_bytes()


@pytest.mark.parametrize("value, message", [(1, "greater than or equal to 2"), ("10", "valid integer")])
def test_holdout_fit_days_is_validated_naming_the_key(value, message):
    import config
    from common.errors import UserError

    assert P.BASE["fit"]["holdout_fit_days"] == 10
    for model in (config.Params, FitView, DemandView):  # the whole file, and the two stages that read it
        with pytest.raises(UserError, match=f"'fit.holdout_fit_days'.*{message}") as ei:
            P.view(model, {"fit.holdout_fit_days": value})
        assert "\n" not in str(ei.value)


@pytest.mark.parametrize("rates", [{236: 300, 237: 120, 161: 120, 211: 2}, {236: 0.3, 237: 0.2}])
def test_the_report_draws_a_month_that_can_be_assessed_and_one_that_cannot(rates):
    from reports import report_fits

    ids = [4, 161, 211, 236, 237]
    doc = holdout.holdout(poisson_trips(rates), ids, DAYS, WINDOW, fit_days=10, min_trips=50, seed=0)
    written = json.loads(dumps_json(doc))  # the report reads results/fit/holdout.json as the stage wrote it
    fit_zones = pl.DataFrame({"LocationID": ids, "zone": [f"z{i}" for i in ids], "rank": [5, 3, 4, 1, 2]})
    ctx = report_fits.holdout_context(written, fit_zones)
    assert ctx["figure"].startswith("<svg") and [r["LocationID"] for r in ctx["rows"]] == [236, 237, 161, 211, 4]
    assessed = doc["overall"]["zones_assessed"] > 0
    assert (ctx["judged"] is not None) == assessed
    assert ("all assessed zones" in ctx["figure"]) == assessed
