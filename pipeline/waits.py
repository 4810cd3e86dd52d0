"""The observed wait to pickup per zone (``on_scene_datetime - request_datetime``), as ``clean`` counts it.

``clean`` counts, each month, the modelling set's trips per pickup zone and wait in whole seconds
(:func:`month_counts`: TLC times are whole seconds, so the counts are the waits exactly, and a month's
counts are small); :func:`summarise` adds the months up and gives each zone its mean, its quantiles and its
histogram (:mod:`common.contracts.waits`). A quantile is numpy's default (``linear``): the order statistics
around q (n - 1) interpolated, so the median of an even number of waits is the mean of the middle two.
A trip without an on-scene time, or with one before its request, has no wait.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from common.contracts.waits import BIN_S, N_BINS, QUANTILES, Waits, ZoneWaits

WAIT = "wait_s"


def wait_seconds(request: str = "request", on_scene: str = "on_scene") -> pl.Expr:
    """The wait in whole seconds; null where there is none (no on-scene time, or one before the request)."""
    w = (pl.col(on_scene) - pl.col(request)).dt.total_seconds()
    return pl.when(w >= 0).then(w).otherwise(None).alias(WAIT)


def month_counts(frame: pl.LazyFrame, wait: pl.Expr) -> pl.LazyFrame:
    """Trips per (PULocationID, wait) of ``frame`` (the month's modelling-set rows); the wait null for none."""
    return frame.group_by(pl.col("PULocationID").cast(pl.Int64), wait.alias(WAIT)).agg(pl.len().alias("n"))


def quantiles(values: np.ndarray, counts: np.ndarray, qs=QUANTILES) -> tuple[float, ...]:
    """The quantiles ``qs`` of the sample with ``counts[k]`` copies of the sorted ``values[k]`` (linear)."""
    cum = np.cumsum(counts)
    n = int(cum[-1])

    def order(k: np.ndarray) -> np.ndarray:  # the k-th smallest (0-based)
        return values[np.searchsorted(cum, k, side="right")]

    h = np.asarray(qs) * (n - 1)
    lo = np.floor(h).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    return tuple(float(x) for x in order(lo) + (h - lo) * (order(hi) - order(lo)))


def summarise(months: list[pl.DataFrame]) -> Waits:
    """The months' counts (:func:`month_counts`, collected) added up, per pickup zone."""
    counts = (pl.concat(months).group_by("PULocationID", WAIT).agg(pl.col("n").sum())
              .sort("PULocationID", WAIT, nulls_last=True))
    zones = []
    for (z,), g in counts.group_by("PULocationID", maintain_order=True):
        has = g.filter(pl.col(WAIT).is_not_null())
        values, n = has[WAIT].to_numpy().astype(np.int64), has["n"].to_numpy().astype(np.int64)
        bins = np.minimum(values // BIN_S, N_BINS - 1)
        hist = np.bincount(bins, weights=n, minlength=N_BINS).astype(np.int64) if len(n) else np.zeros(N_BINS, int)
        waits = int(n.sum())
        zones.append(ZoneWaits(int(z), int(g["n"].sum()), waits,
                               float((values * n).sum() / waits) if waits else None,
                               quantiles(values, n) if waits else None, tuple(int(x) for x in hist)))
    return Waits(tuple(zones))
