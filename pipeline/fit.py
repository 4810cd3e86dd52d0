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

Per zone and time bin (``demand.bins``; the funnel's ``bins``, or its one window) the same
exponential fits and tests are made on the gaps within each day's bin (``results/fit/bins.csv``),
with a QQ summary (the probability-plot correlation ``qq_r`` of 400 Hazen quantiles), and two
tests of the assumption the paper makes inside a bin, that the rate is constant:

* the index of dispersion of the per-minute counts *within each day's bin* (each minute's count
  against that day's mean in the bin, pooled over the days: sum_d sum_m (c_dm - cbar_d)^2 / cbar_d
  ~ chi2(sum_d (M - 1)) for M minutes, one-sided: a rate that moves within the bin spreads the
  counts). Unlike the pooled index (``dispersion_index``, the window's test above, reported beside
  it), it does not count the day-to-day changes of level, which the held-out validation measures;
* a trend test: the score (Rao) test of the slope of a Poisson regression of the per-minute counts,
  summed over the days, on the minute (log-linear rate). Why this one: it is the likelihood test
  for a rate that rises or falls through the bin, it is closed-form (no iteration, so no failure to
  converge on a sparse bin) and, the counts being summed over days, exact whatever each day's
  level (a day's factor moves every minute alike). ``trend_ratio`` is the second half's pickups
  over the first half's.

A bin is flagged where either rejects at a family-wise level of 1% over every test of the run
(Holm's step-down over the 2 x tested zone-bins; ``*_p_holm`` are the adjusted p-values):
``overdispersed``, ``trend``, ``overdispersed+trend``; ``ok`` otherwise; ``too_few_arrivals`` as
for the zones. The top zones are still selected on the whole span's pickups.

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
from statsmodels.stats.multitest import multipletests

from common import paths
from common.errors import UserError, run_main
from common.io import atomic_outputs, read_json, read_table, write_json
from pipeline.holdout import HOLDOUT, holdout
from common.contracts.fits import BIN_COLUMNS, CONSTANCY_FWER
from common.params import load
from pipeline.schema import FitParams, FitView, clock_seconds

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
    return clock_seconds(t)  # 24:00 included (the end of the day, for the last bin)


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


def minute_counts(t_s: np.ndarray, day_idx: np.ndarray, n_days: int, window_s: int) -> np.ndarray:
    """(days, minutes) pickups per minute of the bin; a last part-minute joins the last minute."""
    n_min = window_s // 60
    minute = np.minimum(t_s // 60, n_min - 1)
    return np.bincount(day_idx * n_min + minute, minlength=n_days * n_min).reshape(n_days, n_min)


def dispersion(t_s: np.ndarray, day_idx: np.ndarray, n_days: int, window_s: int) -> dict[str, float]:
    """Index of dispersion of per-minute counts over all (day, minute) bins."""
    counts = minute_counts(t_s, day_idx, n_days, window_s).ravel().astype(float)
    mean = counts.mean()
    var = counts.var(ddof=1)
    index = var / mean if mean > 0 else np.nan
    dof = counts.size - 1
    stat = dof * index
    p = 2 * min(stats.chi2.cdf(stat, dof), stats.chi2.sf(stat, dof)) if mean > 0 else np.nan
    return {"minute_count_mean": float(mean), "dispersion_index": float(index), "dispersion_pvalue": float(min(p, 1.0))}


def minute_exposure(window_s: int) -> np.ndarray:
    """Seconds of each minute of :func:`minute_counts` (60, the last one with the part-minute)."""
    e = np.full(window_s // 60, 60.0)
    e[-1] += window_s % 60
    return e


def within_day_dispersion(counts: np.ndarray, exposure: np.ndarray) -> dict[str, float]:
    """Per-minute counts against each day's own mean in the bin, pooled over the days.

    Pearson's statistic sum_d sum_m (c_dm - e_dm)^2 / e_dm, e_dm = c_d. * exposure_m / W, is
    chi2(sum_d (M - 1)) for a rate constant within each day's bin (days without a pickup add
    nothing); the index is it over its degrees of freedom, 1 for a Poisson process; the p-value
    one-sided (a rate that moves within the bin spreads the counts). Given each day's total the
    counts are multinomial: with equal minutes the statistic's mean is exactly its degrees of
    freedom and its variance below the chi-square's, so a sparse bin errs on the safe side."""
    per_day = counts.sum(axis=1)
    days = counts[per_day > 0]
    dof = days.shape[0] * (days.shape[1] - 1)
    if dof < 1:
        return {"within_day_dispersion": np.nan, "within_day_pvalue": np.nan}
    expected = days.sum(axis=1, keepdims=True) * (exposure / exposure.sum())
    stat = float(((days - expected) ** 2 / expected).sum())
    return {"within_day_dispersion": stat / dof, "within_day_pvalue": float(stats.chi2.sf(stat, dof))}


def trend_test(counts: np.ndarray, exposure: np.ndarray) -> dict[str, float]:
    """Score test of the slope b in log rate = a + b x (x: the minute's middle) of the per-minute
    counts summed over the days: z = U / sqrt(I), U = sum x_m (y_m - mu_m), I = sum mu_m (x_m - xbar)^2
    with mu_m = Y exposure_m / W and xbar the mu-weighted mean (the information left once the
    intercept is fitted); two-sided p. Given the days' levels the summed counts are Poisson with
    these means under a constant rate, so a day busier than another changes nothing."""
    y = counts.sum(axis=0).astype(np.float64)
    total = y.sum()
    x = np.cumsum(exposure) - exposure / 2  # seconds into the bin
    mu = total * exposure / exposure.sum()
    xbar = float((mu * x).sum() / total) if total > 0 else 0.0
    info = float((mu * (x - xbar) ** 2).sum())
    if total <= 0 or info <= 0:
        return {"trend_z": np.nan, "trend_pvalue": np.nan}
    z = float((x * (y - mu)).sum() / np.sqrt(info))
    return {"trend_z": z, "trend_pvalue": float(2 * stats.norm.sf(abs(z)))}


def half_ratio(t_s: np.ndarray, window_s: int) -> float:
    """Pickups in the second half of the bin over those in the first (nan without any in the first)."""
    second = int(np.sum(2 * t_s >= window_s))
    first = len(t_s) - second
    return second / first if first else np.nan


def qq_r(x: np.ndarray) -> float:
    """Probability-plot correlation of the gaps' quantiles with the exponential's (1 for a perfect fit)."""
    _, theo, emp = qq_points(x, QQ_POOLED_POINTS)
    return float(np.corrcoef(theo, emp)[0, 1]) if np.ptp(emp) > 0 else np.nan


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


def _bin_record(t: np.ndarray, day_idx: np.ndarray, jitter: np.ndarray | None, n_days: int, width_s: int,
                min_arrivals: int) -> dict:
    """The tests of one zone's pickups in one bin (``t``: seconds since the bin's start)."""
    per_day, _ = gaps_by_day(t, day_idx, jitter)
    x = np.concatenate(per_day) if per_day else np.zeros(0)
    rec = {"pickups": len(t), "days_observed": int(len(np.unique(day_idx))), "n_gaps": len(x),
           "rate_per_hour": len(t) / (n_days * width_s / 3600), "flag": "too_few_arrivals"}
    if len(t):  # the pooled index, as zones.csv gives it (also to a zone too small for the tests)
        rec.update(dispersion(t, day_idx, n_days, width_s))
    if len(x):
        rec["mean_interarrival_s"] = float(x.mean())
    if len(x) < min_arrivals or x.mean() <= 0:
        return rec
    counts, exposure = minute_counts(t, day_idx, n_days, width_s), minute_exposure(width_s)
    rec.update(**exponential_tests(x), qq_r=qq_r(x), trend_ratio=half_ratio(t, width_s), flag="ok")
    rec.update(**within_day_dispersion(counts, exposure), **trend_test(counts, exposure))
    return rec


def constancy_flags(table: pl.DataFrame, level: float = CONSTANCY_FWER) -> pl.DataFrame:
    """Holm's adjustment over every within-day dispersion and trend p-value of the table, and the flags."""
    tested = table["flag"] == "ok"
    pvals = np.concatenate([table["within_day_pvalue"].to_numpy(), table["trend_pvalue"].to_numpy()])
    family = np.concatenate([tested.to_numpy()] * 2) & np.isfinite(pvals)
    adj = np.full(len(pvals), np.nan)
    if family.any():
        adj[family] = multipletests(pvals[family], method="holm")[1]
    n = table.height
    over, trend = adj[:n] < level, adj[n:] < level
    flag = np.where(over & trend, "overdispersed+trend",
                    np.where(over, "overdispersed", np.where(trend, "trend", "ok")))
    return table.with_columns(
        pl.Series("within_day_p_holm", adj[:n]).fill_nan(None),
        pl.Series("trend_p_holm", adj[n:]).fill_nan(None),
        pl.when(tested).then(pl.Series(flag)).otherwise(pl.col("flag")).alias("flag"),
    )


def fit_bins(trips: pl.DataFrame, zone_table: pl.DataFrame, days: list[dt.date], p: FitParams, seed: int,
             bins: list[list[str]]) -> pl.DataFrame:
    """Per zone (``zone_table``'s, in rank order) and bin: the exponential fits and the constant-rate tests.

    Each zone's pickups get the jitter :func:`fit_zones` gives them (the same draws, in the same
    order), so with one bin the gaps, the tests and the dispersion are those of ``zones.csv``."""
    span = [bins[0][0], bins[-1][1]]
    edges = [(_seconds(a) - _seconds(span[0]), _seconds(b) - _seconds(span[0])) for a, b in bins]
    day_of = {d: i for i, d in enumerate(days)}
    trips = window_times(trips.filter(pl.col("PULocationID").is_in(zone_table["LocationID"].to_list())), span)
    trips = trips.sort(["PULocationID", "date", "t_s"])
    by_zone = {k[0]: g for k, g in trips.group_by("PULocationID", maintain_order=True)}
    rows = []
    zone_rows = zone_table.sort("rank").select("LocationID", "zone", "rank", "selected").iter_rows()
    for zid, name, rank, selected in zone_rows:
        g = by_zone.get(zid)
        t = g["t_s"].to_numpy() if g is not None else np.zeros(0, dtype=np.int64)
        day_idx = np.array([day_of[d] for d in g["date"].to_list()], dtype=np.int64) if g is not None else t
        jitter = np.random.default_rng([seed, zid]).uniform(0.0, 1.0, size=len(t)) if p.jitter_ties else None
        for k, ((a, b), (start, end)) in enumerate(zip(edges, bins)):
            inside = (t >= a) & (t < b)
            rec = dict.fromkeys(BIN_COLUMNS)
            rec.update(LocationID=zid, zone=name, rank=rank, selected=selected, bin=k, start=start, end=end)
            rec.update(_bin_record(t[inside] - a, day_idx[inside], None if jitter is None else jitter[inside],
                                   len(days), b - a, p.min_arrivals))
            rows.append(rec)
    numbers = dict.fromkeys(BIN_COLUMNS[BIN_COLUMNS.index("rate_per_hour"):-1], pl.Float64)
    table = pl.DataFrame(rows, schema_overrides={"selected": pl.Boolean, **numbers},
                         infer_schema_length=None).select(BIN_COLUMNS)
    return constancy_flags(table)


def funnel_bins(funnel: dict) -> list[list[str]]:
    """The time bins clean kept (the funnel's ``bins``, or its one ``window``), checked against its window."""
    bins = funnel.get("bins") or [funnel["window"]]
    if [bins[0][0], bins[-1][1]] != list(funnel["window"]):
        raise UserError(f"{paths.FUNNEL}: bins {bins} do not span the window {funnel['window']} (rerun clean)")
    return bins


def bins_summary(table: pl.DataFrame) -> str:
    """One line: zone-bins tested and flagged, and the flagged share per bin when several."""
    tested = table.filter(pl.col("flag") != "too_few_arrivals")
    flagged = tested.filter(pl.col("flag") != "ok")
    per_bin = (tested.group_by("bin", "start", maintain_order=True)
               .agg((pl.col("flag") != "ok").sum().alias("flagged"), pl.len().alias("n")))
    detail = "" if per_bin.height < 2 else "; flagged per bin: " + ", ".join(
        f"{s} {f}/{n}" for _, s, f, n in per_bin.iter_rows())
    return (f"per bin: {tested.height} zone-bins tested, {flagged.height} flagged at family-wise "
            f"{CONSTANCY_FWER:.0%} (Holm; {dict(flagged['flag'].value_counts(sort=True).iter_rows())}){detail}")


def main() -> None:
    params = load(FitView)
    funnel = read_json(paths.FUNNEL)
    trips = read_table(paths.CLEAN_TRIPS, paths.FIT_TRIP_COLUMNS)
    zones = read_table(paths.ZONES_TABLE, paths.FIT_ZONE_COLUMNS)
    bins = funnel_bins(funnel)
    zone_table, daily, qq, selection = fit_zones(trips, zones, params.fit, params.seed, funnel["window"])
    days = [dt.date.fromisoformat(d) for d in selection["days"]]
    selection["min_arrivals"] = params.fit.min_arrivals  # below it a zone is flagged, not tested (the report says)
    if len(bins) > 1:  # for demand; one bin is the window itself
        selection["bins"] = bins
    bin_table = fit_bins(trips, zone_table, days, params.fit, params.seed, bins)
    held = holdout(trips, zone_table["LocationID"].to_list(), days, funnel["window"], params.fit.holdout_fit_days,
                   params.fit.min_arrivals, params.seed)
    outputs = (paths.FIT_ZONES, paths.FIT_DAILY, paths.FIT_QQ, paths.FIT_SELECTED, HOLDOUT, paths.FIT_BINS)
    with atomic_outputs(*outputs) as (tz, td, tq, ts, th, tb):
        zone_table.write_csv(tz, float_precision=6)
        daily.write_csv(td, float_precision=4)
        qq.write_csv(tq)
        write_json(ts, selection)
        write_json(th, held)
        bin_table.write_csv(tb, float_precision=6)
    ok = zone_table.filter(pl.col("flag") == "ok").height
    print(f"fitted {ok} zones ({zone_table.height - ok} flagged); selected {selection['zones']}", file=sys.stderr)
    print(bins_summary(bin_table), file=sys.stderr)
    o = held["overall"]
    cov = "n/a" if o["coverage_90"] is None else f"{o['coverage_90']:.3f}"
    print(f"held out {o['days_held_out']} of {o['days_fit'] + o['days_held_out']} days: 90% Poisson coverage {cov} "
          f"over {o['zones_assessed']} zones; verdicts {o['verdicts']}", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
