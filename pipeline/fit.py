"""Stage ``fit``: is demand Poisson? Exponential interarrival fits per zone.

For each network zone, the pickups of each weekday window form one sample path;
interarrival times are gaps between consecutive pickups of the same day (never
across days or windows). Per zone we report:

* the exponential MLE of the mean interarrival (the mean gap) and the
  count-based rate ``pickups / (days * window)``, which the demand model uses;
* a Kolmogorov-Smirnov test with the Lilliefors correction for the estimated
  rate (statsmodels) and the Anderson-Darling test for the exponential (scipy,
  p-value interpolated from its table, so clipped to [0.01, 0.15]);
* the mean interarrival of each day and its spread across days (the paper's
  "deviation across weekdays"), as standard deviation and coefficient of variation;
* the index of dispersion (variance / mean) of per-minute pickup counts with its
  chi-square test: 1 for a homogeneous Poisson process, > 1 when the rate varies;
* empirical-versus-exponential quantiles for QQ plots, pooled and per day.

Ties: TLC timestamps are truncated to the second, so several pickups can share a
second and give zero gaps, which no continuous distribution produces. With
``fit.jitter_ties`` (default) each pickup time is spread uniformly within its
recorded second (seeded per zone from ``seed``): for a Poisson process this is
exactly the conditional law of the true times given the truncated ones. Without it
the zero gaps are kept as they are. The count of same-second pickups is reported
either way. Rates are count-based and unaffected.

Zones with fewer than ``fit.min_arrivals`` interarrivals are flagged
``too_few_arrivals`` and get no test. The top ``fit.top_zones`` zones by weekday
pickups are selected for the demand model.

The stage also validates the count model on held-out days (:mod:`pipeline.holdout`,
``results/fit/holdout.json``): fitted on the first ``fit.holdout_fit_days`` weekdays,
scored on the rest. It reads the same trips and changes none of the outputs above.
"""

from __future__ import annotations

import datetime as dt
import sys
import warnings

import numpy as np
import polars as pl
from scipy import stats
from statsmodels.stats.diagnostic import lilliefors

import config as params_mod
from common import paths
from common.errors import UserError, run_main
from common.io import atomic_outputs, read_json, write_json
from pipeline.holdout import HOLDOUT, holdout
from pipeline.schema import FitParams

QQ_POOLED_POINTS = 400
QQ_DAILY_POINTS = 60
QQ_SCHEMA = {"LocationID": pl.Int64, "date": pl.String, "p": pl.Float64, "exponential_s": pl.Float64,
             "empirical_s": pl.Float64}
ZONE_COLUMNS = (
    "LocationID", "zone", "pickups", "rank", "selected", "days_observed", "n_gaps", "same_second",
    "mean_interarrival_s", "rate_per_hour", "daily_mean_sd_s", "daily_mean_cv",
    "ks_stat", "ks_pvalue", "ad_stat", "ad_crit_5pct", "ad_pvalue",
    "minute_count_mean", "dispersion_index", "dispersion_pvalue", "flag",
)


def _seconds(t: str) -> int:
    x = dt.time.fromisoformat(t)
    return x.hour * 3600 + x.minute * 60 + x.second


def window_times(trips: pl.DataFrame, window: list[str]) -> pl.DataFrame:
    """Add ``t_s``: pickup time in seconds since the window's start on its date."""
    start = _seconds(window[0])
    p = pl.col("pickup")
    tod = p.dt.hour().cast(pl.Int32) * 3600 + p.dt.minute().cast(pl.Int32) * 60 + p.dt.second().cast(pl.Int32)
    return trips.with_columns((tod - start).alias("t_s"))


def gaps_by_day(times: np.ndarray, day_idx: np.ndarray, jitter: np.ndarray | None) -> tuple[list[np.ndarray], int]:
    """Interarrival gaps within each day, and the number of same-second pickups.

    ``day_idx`` is sorted and ``times`` (whole seconds) sorted within each day;
    ``jitter`` (uniform in [0, 1), or None) is added to the times before the gaps.
    """
    same_second = int(np.sum((np.diff(times) == 0) & (np.diff(day_idx) == 0)))
    t = times.astype(float) if jitter is None else times + jitter
    bounds = np.flatnonzero(np.diff(day_idx)) + 1
    return [np.diff(np.sort(seg)) for seg in np.split(t, bounds)], same_second


def qq_points(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, exponential quantile, empirical quantile) at k Hazen plotting positions."""
    n = len(x)
    k = min(k, n)
    p = (np.arange(1, k + 1) - 0.5) / k
    emp = np.quantile(x, p, method="hazen")
    theo = -np.mean(x) * np.log1p(-p)
    return p, theo, emp


def exponential_tests(x: np.ndarray) -> dict[str, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # p-values outside the tables are clipped; we say so in the docs
        ks_stat, ks_p = lilliefors(x, dist="exp", pvalmethod="table")
        ad = stats.anderson(x, dist="expon")
        ad_p = stats.anderson(x, dist="expon", method="interpolate").pvalue
    crit5 = float(ad.critical_values[list(ad.significance_level).index(5.0)])
    return {
        "ks_stat": float(ks_stat), "ks_pvalue": float(ks_p),
        "ad_stat": float(ad.statistic), "ad_crit_5pct": crit5, "ad_pvalue": float(ad_p),
    }


def dispersion(t_s: np.ndarray, day_idx: np.ndarray, n_days: int, window_s: int) -> dict[str, float]:
    """Index of dispersion of per-minute counts over all (day, minute) bins."""
    n_min = window_s // 60
    minute = np.minimum(t_s // 60, n_min - 1)
    counts = np.bincount(day_idx * n_min + minute, minlength=n_days * n_min).astype(float)
    mean = counts.mean()
    var = counts.var(ddof=1)
    index = var / mean if mean > 0 else np.nan
    dof = counts.size - 1
    stat = dof * index
    p = 2 * min(stats.chi2.cdf(stat, dof), stats.chi2.sf(stat, dof)) if mean > 0 else np.nan
    return {"minute_count_mean": float(mean), "dispersion_index": float(index), "dispersion_pvalue": float(min(p, 1.0))}


def fit_zones(trips: pl.DataFrame, zones: pl.DataFrame, p: FitParams, seed: int, window: list[str]):
    """Per-zone fits. Returns (zone table, daily table, qq table, selection dict)."""
    window_s = _seconds(window[1]) - _seconds(window[0])
    network = zones.filter(pl.col("in_network"))
    names = dict(zip(network["LocationID"].to_list(), network["zone"].to_list()))
    trips = window_times(trips.filter(pl.col("PULocationID").is_in(list(names))), window)
    if trips.is_empty():
        raise UserError(f"{paths.CLEAN_TRIPS}: no weekday pickups in the network zones of {paths.ZONES_TABLE}")
    dates = sorted(trips["date"].unique().to_list())
    n_days = len(dates)
    day_of = {d: i for i, d in enumerate(dates)}
    trips = trips.sort(["PULocationID", "date", "t_s"])

    pickups = trips.group_by("PULocationID").len().rename({"len": "pickups"})
    ranked = (
        network.select("LocationID").join(pickups, left_on="LocationID", right_on="PULocationID", how="left")
        .with_columns(pl.col("pickups").fill_null(0))
        .sort(["pickups", "LocationID"], descending=[True, False])
        .with_row_index("rank", offset=1)
    )
    top = ranked.height if p.top_zones == "all" else p.top_zones
    if ranked.height < top:
        raise UserError(
            f"fit.top_zones is {p.top_zones} but the network has only {ranked.height} zones ({paths.ZONES_TABLE})"
        )
    selected = ranked.head(top)["LocationID"].to_list()

    rows, daily_rows, qq = [], [], {"LocationID": [], "date": [], "p": [], "exponential_s": [], "empirical_s": []}
    by_zone = {k[0]: g for k, g in trips.group_by("PULocationID", maintain_order=True)}
    for rank, zid, n in ranked.select("rank", "LocationID", "pickups").iter_rows():
        rec = {c: None for c in ZONE_COLUMNS}
        rec.update(LocationID=zid, zone=names[zid], pickups=n, rank=rank, selected=zid in selected,
                   rate_per_hour=n / (n_days * window_s / 3600))
        g = by_zone.get(zid)
        if g is None:
            rec.update(days_observed=0, n_gaps=0, same_second=0, flag="too_few_arrivals")
            rows.append(rec)
            continue
        t = g["t_s"].to_numpy()
        day_idx = np.array([day_of[d] for d in g["date"].to_list()])
        rng = np.random.default_rng([seed, zid])
        jitter = rng.uniform(0.0, 1.0, size=len(t)) if p.jitter_ties else None
        per_day, same_second = gaps_by_day(t, day_idx, jitter)
        x = np.concatenate(per_day)
        rec.update(days_observed=int(len(np.unique(day_idx))), n_gaps=len(x), same_second=same_second)
        rec.update(dispersion(t, day_idx, n_days, window_s))
        day_means = []
        for d_i, gaps in zip(np.unique(day_idx), per_day):
            m = float(gaps.mean()) if len(gaps) else None
            daily_rows.append({"LocationID": zid, "date": dates[d_i], "pickups": len(gaps) + 1,
                               "n_gaps": len(gaps), "mean_interarrival_s": m})
            if m is not None:
                day_means.append(m)
        if len(x):
            rec["mean_interarrival_s"] = float(x.mean())
        if len(day_means) > 1:
            sd = float(np.std(day_means, ddof=1))
            rec.update(daily_mean_sd_s=sd, daily_mean_cv=sd / float(np.mean(day_means)))
        if len(x) < p.min_arrivals or x.mean() <= 0:
            rec["flag"] = "too_few_arrivals"
        else:
            rec.update(exponential_tests(x))
            rec["flag"] = "ok"
            for label, sample, k in [("", x, QQ_POOLED_POINTS)] + [
                (dates[d_i].isoformat(), gaps, QQ_DAILY_POINTS) for d_i, gaps in zip(np.unique(day_idx), per_day) if len(gaps) >= 5
            ]:
                pp, theo, emp = qq_points(sample, k)
                qq["LocationID"] += [zid] * len(pp)
                qq["date"] += [label] * len(pp)
                qq["p"] += pp.tolist()
                qq["exponential_s"] += theo.tolist()
                qq["empirical_s"] += emp.tolist()
        rows.append(rec)

    zone_table = pl.DataFrame(rows, schema_overrides={"selected": pl.Boolean}, infer_schema_length=None).select(ZONE_COLUMNS)
    daily = pl.DataFrame(daily_rows, infer_schema_length=None)
    # An explicit schema: a month too small for any QQ plot still gives a (header-only) table.
    qq_table = pl.DataFrame(qq, schema=QQ_SCHEMA).with_columns(pl.col("p", "exponential_s", "empirical_s").round(4))
    selection = {
        "zones": selected,
        "pickups": ranked.head(top)["pickups"].to_list(),
        "top_zones": p.top_zones,
        "days": [d.isoformat() for d in dates],
        "window": list(window),
        "window_s": window_s,
        "jitter_ties": p.jitter_ties,
    }
    return zone_table, daily, qq_table, selection


def main() -> None:
    params = params_mod.load()
    funnel = read_json(paths.FUNNEL)
    trips = pl.read_parquet(paths.CLEAN_TRIPS)
    zones = pl.read_csv(paths.ZONES_TABLE)
    zone_table, daily, qq, selection = fit_zones(trips, zones, params.fit, params.seed, funnel["window"])
    held = holdout(trips, zone_table["LocationID"].to_list(), [dt.date.fromisoformat(d) for d in selection["days"]],
                   funnel["window"], params.fit.holdout_fit_days, params.fit.min_arrivals, params.seed)
    outputs = (paths.FIT_ZONES, paths.FIT_DAILY, paths.FIT_QQ, paths.FIT_SELECTED, HOLDOUT)
    with atomic_outputs(*outputs) as (tz, td, tq, ts, th):
        zone_table.write_csv(tz, float_precision=6)
        daily.write_csv(td, float_precision=4)
        qq.write_csv(tq)
        write_json(ts, selection)
        write_json(th, held)
    ok = zone_table.filter(pl.col("flag") == "ok").height
    print(f"fitted {ok} zones ({zone_table.height - ok} flagged); selected {selection['zones']}", file=sys.stderr)
    o = held["overall"]
    cov = "n/a" if o["coverage_90"] is None else f"{o['coverage_90']:.3f}"
    print(f"held out {o['days_held_out']} of {o['days_fit'] + o['days_held_out']} days: 90% Poisson coverage {cov} "
          f"over {o['zones_assessed']} zones; verdicts {o['verdicts']}", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
