"""The data half's results as the fits report reads them: the cleaning funnel, the zones and their
distances, the per-zone and per-bin fits, the held-out validation.

Written by ``clean`` (funnel, daily counts), ``zones`` (zone table, summary, outlines, distances) and
``fit`` (zones, daily means, QQ quantiles, selection, held-out validation, bins); read by
``report_fits`` through :func:`read`. The paths are :mod:`common.paths`'; the constants here are what the
writer and the reader must agree on: the columns of ``bins.csv``, the family-wise level its flags are
drawn at, the held-out verdicts.
"""

from __future__ import annotations

from dataclasses import dataclass

import polars as pl

from common import paths
from common.errors import UserError
from common.io import read_json, read_table

# -------------------------------------------------------------------- zones
#: ``results/zones/distances.csv``: both distance readings between every two zones of the network.
DISTANCES = paths.ZONES_SUMMARY.with_name("distances.csv")
DISTANCE_COLUMNS = ("origin", "destination", "haversine_mi", "paper_mi")

# ---------------------------------------------------------------------- fit
BIN_COLUMNS = (
    "LocationID", "zone", "rank", "selected", "bin", "start", "end", "pickups", "days_observed", "n_gaps",
    "rate_per_hour", "mean_interarrival_s", "ks_stat", "ks_pvalue", "ad_stat", "ad_crit_5pct", "ad_pvalue",
    "qq_r",
    "minute_count_mean", "dispersion_index", "dispersion_pvalue", "within_day_dispersion", "within_day_pvalue",
    "within_day_p_holm", "trend_ratio", "trend_z", "trend_pvalue", "trend_p_holm", "flag",
)
CONSTANCY_FWER = 0.01  # family-wise level of bins.csv's constant-rate flags over the whole run (Holm)

# The held-out validation's verdict per zone (results/fit/holdout.json).
TOO_FEW_DAYS = "too few days"
TOO_FEW = "too few trips"
NB_BETTER = "overdispersed: negative binomial fits better"
NB_NO_BETTER = "overdispersed: negative binomial no better"
POISSON_MISSES = "Poisson misses held-out days"
POISSON_HOLDS = "Poisson holds"
VERDICTS = (POISSON_HOLDS, POISSON_MISSES, NB_BETTER, NB_NO_BETTER, TOO_FEW, TOO_FEW_DAYS)

# Numbers read as numbers also where a small month leaves a column empty (a header-only table).
TEST_DTYPES = dict.fromkeys(("ks_stat", "ks_pvalue", "ad_stat", "ad_crit_5pct", "ad_pvalue"), pl.Float64)
QQ_DTYPES = {"LocationID": pl.Int64, "date": pl.String, "p": pl.Float64, "exponential_s": pl.Float64,
             "empirical_s": pl.Float64}
BIN_DTYPES = {c: pl.Float64 for c in BIN_COLUMNS[BIN_COLUMNS.index("rate_per_hour"):-1]}


@dataclass(frozen=True)
class Fits:
    """Everything the fits report shows of the data stages' outputs."""

    funnel: dict
    daily_counts: pl.DataFrame
    zones_summary: dict
    zones: pl.DataFrame
    distances: pl.DataFrame
    fit_zones: pl.DataFrame
    fit_daily: pl.DataFrame
    qq: pl.DataFrame
    selection: dict
    holdout: dict
    bins: pl.DataFrame


def _complete(df: pl.DataFrame, path, columns: list[str]) -> pl.DataFrame:
    """``df``, or a UserError where a row lacks a value in ``columns`` (a file cut short mid-line)."""
    for c in columns:
        if (missing := df[c].null_count()):
            raise UserError(f"{path}: {missing} row(s) without a value in column {c!r} (the file cut short?); "
                            "rerun the fit stage")
    return df


def read() -> Fits:
    """What the fits report reads; a set whose replacement was interrupted (the clean, zones or fit stage
    killed between its renames) is refused in one line, not read half new and half old."""
    from common.outputs import check_complete

    for first in (paths.CLEAN_TRIPS, paths.ZONES_TABLE, paths.FIT_ZONES):  # each set's journal lies by its first
        check_complete(first)
    return Fits(
        funnel=read_json(paths.FUNNEL),
        daily_counts=read_table(paths.DAILY_COUNTS, ("date",), try_parse_dates=True),
        zones_summary=read_json(paths.ZONES_SUMMARY),
        zones=read_table(paths.ZONES_TABLE, ("LocationID", "lat", "lon", "in_network")),
        distances=read_table(DISTANCES, DISTANCE_COLUMNS),
        fit_zones=read_table(paths.FIT_ZONES, ("LocationID", "zone", "rank", "selected", "flag"),
                       schema_overrides=TEST_DTYPES),
        fit_daily=read_table(paths.FIT_DAILY, ("LocationID",), try_parse_dates=True),
        qq=_complete(read_table(paths.FIT_QQ, tuple(QQ_DTYPES), schema_overrides=QQ_DTYPES), paths.FIT_QQ,
                     [c for c in QQ_DTYPES if c != "date"]).with_columns(pl.col("date").fill_null("")),
        selection=read_json(paths.FIT_SELECTED),
        holdout=read_json(paths.FIT_HOLDOUT),
        bins=read_table(paths.FIT_BINS, BIN_COLUMNS, schema_overrides=BIN_DTYPES),
    )
