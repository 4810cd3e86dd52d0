"""The sample city's weekday outside 8-9 AM: each Manhattan zone's day follows a measured profile.

The paper calibrates only the weekday 8-9 AM window. The other hours of a weekday follow the
hour-of-day profile measured on real 2019 TLC samples (:mod:`.measure_profile`, which wrote the
committed :data:`PROFILE_CSV`): per zone with at least :data:`.measure_profile.MIN_TRIPS` (500)
trips, per service zone (Yellow Zone, Boro Zone) otherwise.

A zone's whole weekday is its calibrated morning hour times share[h] / share[8]: its weight in
the out-of-window rows (C) of an hour h is ``m_z * share_z[h] / share_z[8]``, m_z its morning
pickups (the demand table's weekday count, :attr:`.demand.ZoneModel.weight`). The day's size of
C is the plan's (the funnel's category sizes are exact), so these weights are normalised over
the day's Manhattan rows: all out-of-window hours are rescaled by one factor, the same for every
zone and hour. :func:`profile_day_rows` gives the unscaled size: at the default month the plan's
rows of C from Manhattan are a little below it on the weekdays of 1-21 December (the measured
day and the paper's funnel nearly agree) and well below it on the quieter weekdays of 22-31
December. After cleaning, a weekday hour h other than 8 of 1-21 December keeps less than the
profile's level relative to the window's clean rows, in every zone alike (that factor, times the
share of C's Manhattan trips staying in Manhattan, :data:`.demand.DAY_MIX`, times the share
without dirt): the hours other than 8 have the profile's shape, and hour 8 stands above it.
The funnel's exact size of C leaves no room to close that gap. docs/data.md gives the factors.

The rows from the other boroughs, the airports and the unknown zones, whose IDs are synthetic,
keep the synthetic weekday shape :data:`.month.HOURLY_WEEKDAY`; weekends and Christmas keep
:data:`.month.HOURLY_WEEKEND` for every zone. Destinations stay the gravity model of
:mod:`.demand` at every hour.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.samplecity.lookup import MANHATTAN, N_IDS, id_index
from pipeline.samplecity.paper import WINDOW_HOUR

PROFILE_CSV = Path(__file__).with_name("hourly_profile.csv")
HOURS = 24
SHARE_COLUMNS = [f"share_h{h:02d}" for h in range(HOURS)]
#: How far a row's shares may sum from 1 (they are written as round-trip floats).
SUM_TOLERANCE = 1e-12


@cache
def hourly_profile() -> np.ndarray:
    """The measured shares, one row of 24 per LocationID (265 x 24; zeros outside Manhattan)."""
    df = pl.scan_csv(PROFILE_CSV, comment_prefix="#").select("LocationID", *SHARE_COLUMNS).collect()
    ids = df["LocationID"].to_numpy()
    shares = df.select(SHARE_COLUMNS).to_numpy()
    if sorted(ids.tolist()) != sorted(MANHATTAN) or (np.abs(shares.sum(axis=1) - 1) > SUM_TOLERANCE).any() \
            or (shares < 0).any() or (shares[:, WINDOW_HOUR] <= 0).any():
        raise RuntimeError(f"{PROFILE_CSV}: expected a profile summing to 1, with some 8-9 AM pickups, "
                           "for each Manhattan zone")
    out = np.zeros((N_IDS, HOURS))
    out[id_index(ids)] = shares
    return out


def zone_day(morning: np.ndarray) -> np.ndarray:
    """Pickups per LocationID and hour (265 x 24) of days whose 8-9 AM has ``morning`` pickups per
    LocationID (Manhattan only): morning x share[h] / share[8], with hour 8 left out (the window's)."""
    p = hourly_profile()
    day = np.zeros((N_IDS, HOURS))
    man = p[:, WINDOW_HOUR] > 0
    day[man] = morning[man, None] * p[man] / p[man, WINDOW_HOUR, None]
    day[:, WINDOW_HOUR] = 0.0
    return day


def profile_day_rows(morning: np.ndarray) -> float:
    """The out-of-window Manhattan pickups that a day with ``morning`` pickups at 8-9 AM implies."""
    return float(zone_day(morning).sum())


def weekday_weights(manhattan_share: float, morning: np.ndarray, others: np.ndarray,
                    other_hours: np.ndarray) -> np.ndarray:
    """Probabilities of (LocationID, hour) cells (265 x 24) of a weekday's out-of-window row.

    ``manhattan_share`` of the rows go to the Manhattan cells in proportion to :func:`zone_day` of
    ``morning``; the rest to the LocationIDs ``others`` (weights, zero on Manhattan) at the
    hours ``other_hours`` (relative weights, none at 8).
    """
    day = zone_day(morning)
    rest = np.outer(others, other_hours)
    return manhattan_share * day / day.sum() + (1 - manhattan_share) * rest / rest.sum()
