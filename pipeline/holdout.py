"""Validation on held-out days: does the Poisson model fitted on some weekdays predict the others?

Part of stage ``fit`` (``results/fit/holdout.json``). The selected weekdays (``fit``'s ``days``)
are split by date: the first ``fit.holdout_fit_days`` (10, the first two weeks of the default
month) are the *fit days*, the rest are *held out*. For each network zone and time bin (one bin:
the span of ``demand.bins``, the paper's 8-9 AM by default, whatever the bins within it) the daily
pickup count N of the bin is

* predicted as Poisson with the mean of the fit days' counts (the count-based rate the demand
  model uses, restricted to the fit days), with the central 90% prediction interval
  [F⁻¹(0.05), F⁻¹(0.95)]. Counts are discrete, so that interval holds *at least* 90% of a
  Poisson law (``interval_content``, e.g. 98.6% at a mean of 0.5): it is the coverage a correct
  model gives, the figure to compare the observed coverage with;
* scored on the held-out days: coverage (the share of held-out counts inside the interval), and
  the held-out log-likelihood of the counts per trip, Σ log P(N = n) / Σ n;
* tested for overdispersion on the fit days: the index of dispersion D = s² / mean of the daily
  counts, with the one-sided chi-square test (k − 1) D ~ χ²(k − 1) for k fit days;
* where D is significantly above 1, fitted by a negative binomial as well (NB2 by maximum
  likelihood, statsmodels; the method of moments if the optimiser does not converge), scored
  the same way.

The verdict of a zone (first rule that applies; :data:`RULES` says the same in the JSON):

1. ``too few days``: nothing is held out (the month has at most ``fit.holdout_fit_days`` weekdays);
2. ``too few trips``: fewer than ``fit.min_arrivals`` pickups on the fit days;
3. overdispersed (D's p < 0.05): ``overdispersed: negative binomial fits better`` when its
   held-out log-likelihood is above the Poisson's, ``overdispersed: negative binomial no better``
   otherwise;
4. ``Poisson misses held-out days``: more held-out counts outside the interval than its content
   allows (one-sided binomial test, p < 0.05);
5. ``Poisson holds``.

The overall figures pool the zones that are assessed (rules 3-5). The overall coverage gets two
95% intervals: a bootstrap over held-out days (:func:`scipy.stats.bootstrap`, percentile, seeded;
the zones of one day share its weather and events, so days are the independent units), and the
Wilson interval with the zone-days taken as independent (narrower; too narrow when days differ).
"""

from __future__ import annotations

import datetime as dt
import warnings

import numpy as np
import polars as pl
from scipy import stats
from statsmodels.discrete.discrete_model import NegativeBinomial

from common import paths
from common.contracts.fits import (  # noqa: F401  (the verdicts, as the report reads them)
    NB_BETTER, NB_NO_BETTER, POISSON_HOLDS, POISSON_MISSES, TOO_FEW, TOO_FEW_DAYS, VERDICTS,
)

HOLDOUT = paths.FIT_HOLDOUT
LEVEL = 0.90              # the prediction intervals
CI_LEVEL = 0.95           # the interval on the overall coverage
TEST_LEVEL = 0.05         # the overdispersion and the misses tests
BOOTSTRAP_RESAMPLES = 9999
DIGITS = 6

ASSESSED = (POISSON_HOLDS, POISSON_MISSES, NB_BETTER, NB_NO_BETTER)
RULES = {
    TOO_FEW_DAYS: "no held-out day: the month has at most fit.holdout_fit_days weekdays",
    TOO_FEW: "fewer than fit.min_arrivals pickups on the fit days",
    NB_BETTER: "daily counts of the fit days overdispersed (index of dispersion, one-sided chi-square p < 0.05) "
               "and the negative binomial's held-out log-likelihood above the Poisson's",
    NB_NO_BETTER: "overdispersed as above, but the negative binomial's held-out log-likelihood "
                  "not above the Poisson's",
    POISSON_MISSES: "not overdispersed, but more held-out counts outside the 90% Poisson interval than its "
                    "probability content allows (one-sided binomial test, p < 0.05)",
    POISSON_HOLDS: "none of the above",
}


def bin_label(window: list[str]) -> str:
    return f"{window[0]}-{window[1]}"


def split_days(dates: list[dt.date], fit_days: int) -> tuple[list[dt.date], list[dt.date]]:
    """The first ``fit_days`` dates (in date order) are fitted, the rest held out."""
    dates = sorted(dates)
    return dates[:fit_days], dates[fit_days:]


def daily_counts(trips: pl.DataFrame | pl.LazyFrame, zone_ids: list[int], dates: list[dt.date]) -> np.ndarray:
    """Pickups per (zone, date) as a (zones, dates) integer array, rows and columns in the order given."""
    grid = (
        pl.LazyFrame({"LocationID": zone_ids}, schema={"LocationID": pl.Int64}).with_row_index("row")
        .join(pl.LazyFrame({"date": dates}, schema={"date": pl.Date}).with_row_index("col"), how="cross")
    )
    counts = (
        trips.lazy()
        .select(pl.col("PULocationID").cast(pl.Int64).alias("LocationID"), pl.col("date"))
        .filter(pl.col("LocationID").is_in(zone_ids) & pl.col("date").is_in(dates))
        .group_by("LocationID", "date").agg(pl.len().alias("n"))
    )
    table = (
        grid.join(counts, on=["LocationID", "date"], how="left")
        .with_columns(pl.col("n").fill_null(0).cast(pl.Int64))
        .sort("row", "col")
        .collect()
    )
    return table["n"].to_numpy().reshape(len(zone_ids), len(dates))


def poisson_interval(mean, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """Central prediction interval [F⁻¹((1 − level)/2), F⁻¹((1 + level)/2)] of a Poisson count."""
    tail = (1 - level) / 2
    return stats.poisson.ppf(tail, mean), stats.poisson.ppf(1 - tail, mean)


def interval_content(dist, lo, hi) -> np.ndarray:
    """P(lo <= N <= hi) for a frozen discrete distribution: at least ``level`` for its own interval."""
    return dist.cdf(hi) - dist.cdf(lo - 1)


def dispersion_test(counts: np.ndarray) -> tuple[float | None, float | None]:
    """Index of dispersion s² / mean of daily counts and its one-sided (overdispersion) chi-square p."""
    k = len(counts)
    mean = float(np.mean(counts)) if k else 0.0
    if k < 2 or mean <= 0:
        return None, None
    index = float(np.var(counts, ddof=1)) / mean
    return index, float(stats.chi2.sf((k - 1) * index, k - 1))


def fit_negative_binomial(counts: np.ndarray) -> tuple[float, float, str]:
    """(mean, alpha, method) of an NB2 law, Var = mean + alpha mean², fitted to overdispersed counts."""
    y = np.asarray(counts, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # convergence is checked below
        try:
            res = NegativeBinomial(y, np.ones_like(y), loglike_method="nb2").fit(disp=0, maxiter=200)
            mean, alpha = float(np.exp(res.params[0])), float(res.params[1])
            if res.mle_retvals.get("converged") and np.isfinite(mean) and np.isfinite(alpha) and alpha > 0:
                return mean, alpha, "maximum likelihood"
        except (np.linalg.LinAlgError, ValueError):
            pass
    mean = float(y.mean())
    return mean, (float(y.var(ddof=1)) - mean) / mean**2, "method of moments"


def nbinom_law(mean: float, alpha: float):
    n = 1.0 / alpha
    return stats.nbinom(n, n / (n + mean))


def coverage_intervals(inside: np.ndarray, seed: int) -> tuple[dict, dict]:
    """95% intervals on the coverage of an (assessed zones, held-out days) boolean array."""
    k, n = int(inside.sum()), int(inside.size)
    wilson = stats.binomtest(k, n).proportion_ci(CI_LEVEL, method="wilson")
    zone_days = {"level": CI_LEVEL, "method": "Wilson score interval, zone-days taken as independent "
                 "(scipy.stats.binomtest)", "low": _r(wilson.low), "high": _r(wilson.high)}
    per_day = inside.mean(axis=0)
    days = {"level": CI_LEVEL, "method": f"bootstrap over held-out days (scipy.stats.bootstrap, percentile, "
            f"{BOOTSTRAP_RESAMPLES} resamples, seed {seed})", "low": None, "high": None}
    if len(per_day) >= 2:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a degenerate distribution (every day alike) is fine here
            ci = stats.bootstrap((per_day,), np.mean, n_resamples=BOOTSTRAP_RESAMPLES, confidence_level=CI_LEVEL,
                                 method="percentile", rng=np.random.default_rng(seed)).confidence_interval
        days.update(low=_r(ci.low), high=_r(ci.high))
    return days, zone_days


def _r(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return round(x, DIGITS) if np.isfinite(x) else None


def _per_trip(loglik: float, trips: int) -> float | None:
    return _r(loglik / trips) if trips > 0 and np.isfinite(loglik) else None


def assess_zone(fit: np.ndarray, held: np.ndarray, min_trips: int, label: str) -> tuple[dict, dict]:
    """One zone and bin: (its JSON record, the held-out arrays the overall figures pool)."""
    mean = float(fit.mean()) if len(fit) else 0.0
    lo, hi = poisson_interval(mean)
    law = stats.poisson(mean)
    content = float(interval_content(law, lo, hi))
    inside = (held >= lo) & (held <= hi)
    loglik = float(law.logpmf(held).sum())
    index, p_disp = dispersion_test(fit)
    misses = int((~inside).sum())
    p_out = min(1.0, max(0.0, 1 - content))  # a correct model's chance of a count outside its interval
    p_miss = float(stats.binomtest(misses, len(held), p_out, alternative="greater").pvalue) if len(held) else None
    rec = {
        "bin": label, "pickups_fit": int(fit.sum()), "pickups_held_out": int(held.sum()),
        "mean_per_day": _r(mean), "interval_90": [int(lo), int(hi)], "interval_content": _r(content),
        "coverage_90": _r(inside.mean()) if len(held) else None, "misses": misses, "misses_pvalue": _r(p_miss),
        "dispersion": _r(index), "dispersion_pvalue": _r(p_disp),
        "loglik_per_trip": _per_trip(loglik, int(held.sum())), "nb": None, "verdict": None,
    }
    pooled = {"inside": inside, "content": content, "loglik": loglik, "inside_nb": inside, "loglik_nb": loglik,
              "held": held, "mean": mean}
    if not len(held):
        rec["verdict"] = TOO_FEW_DAYS
    elif fit.sum() < min_trips:
        rec["verdict"] = TOO_FEW
    elif p_disp is not None and p_disp < TEST_LEVEL:
        nb_mean, alpha, how = fit_negative_binomial(fit)
        nb = nbinom_law(nb_mean, alpha)
        nb_lo, nb_hi = nb.ppf((1 - LEVEL) / 2), nb.ppf(1 - (1 - LEVEL) / 2)
        nb_inside = (held >= nb_lo) & (held <= nb_hi)
        nb_loglik = float(nb.logpmf(held).sum())
        rec["nb"] = {"mean_per_day": _r(nb_mean), "alpha": _r(alpha), "method": how,
                     "interval_90": [int(nb_lo), int(nb_hi)], "coverage_90": _r(nb_inside.mean()),
                     "loglik_per_trip": _per_trip(nb_loglik, int(held.sum()))}
        rec["verdict"] = NB_BETTER if nb_loglik > loglik else NB_NO_BETTER
        pooled.update(inside_nb=nb_inside, loglik_nb=nb_loglik)
    elif p_miss is not None and p_miss < TEST_LEVEL:
        rec["verdict"] = POISSON_MISSES
    else:
        rec["verdict"] = POISSON_HOLDS
    return rec, pooled


def validate(counts: np.ndarray, zone_ids: list[int], dates: list[dt.date], fit_days: int, min_trips: int,
             window: list[str], seed: int) -> dict:
    """The holdout.json document for a (zones, dates) count array whose columns are in date order."""
    fit_dates, held_dates = split_days(dates, fit_days)
    nf = len(fit_dates)
    label = bin_label(window)
    zones, pooled = {}, []
    for zid, row in sorted(zip(zone_ids, counts), key=lambda t: t[0]):
        rec, pool = assess_zone(row[:nf], row[nf:], min_trips, label)
        zones[str(zid)] = rec
        if rec["verdict"] in ASSESSED:
            pooled.append(pool)
    held_trips = sum(zones[str(z)]["pickups_held_out"] for z in zone_ids if zones[str(z)]["verdict"] in ASSESSED)
    overall = {
        "bins": [label], "coverage_90": None, "coverage_90_ci": None, "coverage_90_ci_zone_days": None,
        "interval_content": None, "coverage_90_with_nb": None,
        "loglik_per_trip": None, "loglik_per_trip_with_nb": None,
        "days_fit": nf, "days_held_out": len(held_dates),
        "fit_days": [d.isoformat() for d in fit_dates], "held_out_days": [d.isoformat() for d in held_dates],
        "zones": len(zone_ids), "zones_assessed": len(pooled), "zone_days_assessed": len(pooled) * len(held_dates),
        "pickups_fit": int(counts[:, :nf].sum()), "pickups_held_out": int(counts[:, nf:].sum()),
        "pickups_held_out_assessed": held_trips, "min_trips": min_trips,
        "verdicts": {v: sum(z["verdict"] == v for z in zones.values()) for v in VERDICTS},
        "by_day": [],
    }
    if pooled:
        inside = np.array([p["inside"] for p in pooled])
        inside_nb = np.array([p["inside_nb"] for p in pooled])
        by_days, by_zone_days = coverage_intervals(inside, seed)
        overall.update(
            coverage_90=_r(inside.mean()), coverage_90_ci=by_days, coverage_90_ci_zone_days=by_zone_days,
            interval_content=_r(np.mean([p["content"] for p in pooled])), coverage_90_with_nb=_r(inside_nb.mean()),
            loglik_per_trip=_per_trip(sum(p["loglik"] for p in pooled), held_trips),
            loglik_per_trip_with_nb=_per_trip(sum(p["loglik_nb"] for p in pooled), held_trips),
        )
        observed = np.array([p["held"] for p in pooled]).sum(axis=0)
        predicted = sum(p["mean"] for p in pooled)
        overall["by_day"] = [
            {"date": d.isoformat(), "coverage_90": _r(c), "coverage_90_with_nb": _r(c_nb), "pickups": int(n),
             "predicted": _r(predicted)}
            for d, c, c_nb, n in zip(held_dates, inside.mean(axis=0), inside_nb.mean(axis=0), observed)
        ]
    return {
        "overall": overall,
        "zones": zones,
        "method": {
            "split": f"the first fit.holdout_fit_days ({fit_days}) of the selected weekdays are fitted, "
                     "the rest held out",
            "model": "daily pickups of a zone and bin ~ Poisson(mean of the fit days' counts)",
            "interval": f"central {LEVEL:.0%} prediction interval [F^-1({(1 - LEVEL) / 2:.2f}), "
                        f"F^-1({1 - (1 - LEVEL) / 2:.2f})]; interval_content is its probability under the model",
            "loglik_per_trip": "sum over held-out zone-days of log P(N = n), divided by the held-out pickups",
            "dispersion": "variance / mean of the fit days' daily counts; p: one-sided chi-square, "
                          "(k - 1) D ~ chi2(k - 1)",
            "negative_binomial": "NB2 (Var = mean + alpha mean^2) by maximum likelihood (statsmodels), fitted "
                                 "only where the counts are overdispersed",
            "overall": "pooled over the assessed zones (verdicts other than 'too few trips' and 'too few days'); "
                       "'with_nb' uses the negative binomial where it was fitted; by_day: each held-out day, "
                       "its pickups and the Poisson model's expectation (the sum of the zones' means)",
            "verdicts": RULES,
        },
    }


def holdout(trips: pl.DataFrame, zone_ids: list[int], dates: list[dt.date], window: list[str], fit_days: int,
            min_trips: int, seed: int) -> dict:
    """Count the pickups (polars, lazily) and validate: the document :data:`HOLDOUT` holds."""
    return validate(daily_counts(trips, zone_ids, dates), zone_ids, dates, fit_days, min_trips, window, seed)
