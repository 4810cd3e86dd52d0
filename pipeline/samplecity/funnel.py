"""The cleaning funnel: exact row counts of each category of the month, and the dirt of real files.

The month is built from row categories whose sizes (:func:`category_sizes`) make the appendix's
funnel come out exactly; the rows of the dirty category carry exactly one kind of dirt
(:func:`apply_dirt`), each breaking one of the appendix's cleaning rules.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np

from pipeline.samplecity.dates import CALIBRATED, STRAY_DAYS, MonthCalendar
from pipeline.samplecity.paper import paper_demand, paper_funnel
from pipeline.samplecity.trips import (
    CLEAN_DURATION_S, CONGESTION_SURCHARGE, IMPROVEMENT_SURCHARGE, MTA_TAX, choice, set_total,
)

#: 8-9 AM weekday pickups of the component zones missing from the paper's table, and of the
#: isolated zones (synthetic, all below the table's minimum of 155, so the table's top 20 stay
#: the top 20). Five of them (12, 120, 127, 128, 243) are among the 63 zones of the authors'
#: published demand, which publishes none of their pairs (all under 15 trips): their trips all go
#: to unpublished pairs, at most 14 each, or out of the 63 (:mod:`.demand`).
SMALL_ZONE_PICKUPS = {12: 96, 120: 41, 127: 118, 128: 23, 194: 12, 243: 137, 153: 3, 202: 6, 103: 0}

#: Kinds of dirt of the A2 rows (window, Manhattan, failing one cleaning rule) and their shares.
#: Each A2 row carries exactly one kind. Shares are set so that the mandated-surcharge and
#: passenger rules dominate, as in real 2019 files; the congestion kind is what makes
#: ``congestion_surcharge: [0.0, 2.5]`` pass about 96% instead of 93%.
DIRT_MIX = {
    "congestion": 0.450,     # congestion_surcharge 0.0 (a few -2.5)
    "passengers": 0.365,     # passenger_count 0
    "trip_time": 0.060,      # under 60 s (some dropoffs before pickups) or over 7200 s
    "ratecode": 0.035,       # RatecodeID 2-6 or 99
    "distance": 0.030,       # 0, negative, or over 20 mi
    "mta_tax": 0.025,        # 0.0 or -0.5
    "fare": 0.012,           # fare 0, or a refund with negative fare and total
    "nulls": 0.010,          # VendorID, passenger_count, RatecodeID, store_and_fwd_flag, payment_type null
    "improvement": 0.008,    # improvement_surcharge 0.0 or -0.3
    "outside_month": 0.005,  # pickup dated on the eve of the month, the next month's 1st, or 2008-12-31
}
#: Share of the rows that fail the window or Manhattan step (C, B) that carry some dirt too.
BACKGROUND_DIRT_RATE = 0.07

# What each kind of dirt writes (synthetic shares, within the kind's rows):
CONGESTION_DIRT_ZERO_SHARE = 0.95   # congestion surcharge 0.0; the rest a refund, -2.50
TRIP_TIME_NEGATIVE_SHARE = 0.10     # dropoff before pickup, by up to ...
TRIP_TIME_NEGATIVE_MAX_S = 600      # ... 10 minutes
TRIP_TIME_SHORT_SHARE = 0.85        # under a minute (negatives included); the rest over 2 hours
SECONDS_PER_DAY = 86_400            # the longest spoilt trip time
RATECODE_DIRT = (np.array([2, 3, 4, 5, 6, 99]), np.array([0.15, 0.05, 0.05, 0.6, 0.05, 0.1]))
DISTANCE_DIRT_CUTS = (0.7, 0.75)    # cumulative: 0 mi below the first, negative below the second
LONG_DISTANCE_DIRT_MI = (20.01, 60)  # the rest: one distance over 20 mi, drawn in this range
MTA_TAX_DIRT_ZERO_SHARE = 0.8       # MTA tax 0.0; the rest -0.50
REFUND_SHARE = 0.5                  # fare dirt: a refund (negative fare); the rest fare 0
MIN_REFUND = 4.0                    # a refund's fare is at least this much below zero
IMPROVEMENT_DIRT_ZERO_SHARE = 0.7   # improvement surcharge 0.0; the rest -0.30
#: Shares of the dates of pickups outside the month (dirt): the eve of the month (2019-11-30 for
#: December 2019), the first day of the next month (2020-01-01) and a stray (2008-12-31).
OUTSIDE_MONTH_SHARES = (0.6, 0.3, 0.1)


def outside_month_dates(cal: MonthCalendar) -> tuple[dt.date, dt.date, dt.date]:
    return cal.eve, cal.next_start, STRAY_DAYS[0]


# ------------------------------------------------------------------------ the categories
@dataclass(frozen=True)
class Categories:
    """Row counts of the categories the month is built from (see :func:`category_sizes`)."""

    outside_window: int          # C: pickup time of day outside 08:00-09:00
    not_manhattan: int           # B: window rows with pickup or dropoff outside Manhattan
    dirty: dict[str, int]        # A2: window Manhattan rows failing one cleaning rule, by kind
    table: dict[int, int]        # A1: clean weekday rows of 1-21 December (of days 1-21), by pickup zone
    weekend: int                 # A1: clean rows of the weekend days of 1-21 December (of days 1-21)
    holiday: int                 # A1: clean rows of 22-31 December (other months: of the 22nd to the end)

    @property
    def window(self) -> int:
        return self.not_manhattan + self.manhattan

    @property
    def manhattan(self) -> int:
        return sum(self.dirty.values()) + self.clean

    @property
    def clean(self) -> int:
        return self.before_holiday + self.holiday

    @property
    def before_holiday(self) -> int:
        return sum(self.table.values()) + self.weekend

    @property
    def rows(self) -> int:
        return self.outside_window + self.window

    def funnel(self) -> dict[str, int]:
        """Rows left after each of the pipeline's cleaning steps."""
        return {"raw": self.rows, "window": self.window, "manhattan": self.manhattan,
                "clean": self.clean, "before_holiday": self.before_holiday,
                "weekdays": sum(self.table.values())}


def largest_remainder(shares: np.ndarray, total: int) -> np.ndarray:
    """Integers proportional to ``shares`` summing exactly to ``total`` (Hamilton's method)."""
    shares = np.asarray(shares, dtype=float)
    raw = shares / shares.sum() * total
    out = np.floor(raw).astype(np.int64)
    short = total - int(out.sum())
    order = np.lexsort((np.arange(len(raw)), -(raw - out)))  # ties: lowest index first
    out[order[:short]] += 1
    return out


def demand_table() -> dict[int, int]:
    """Clean weekday 8-9 AM rows of 1-21 December per pickup zone in the full month: the paper's
    demand table and :data:`SMALL_ZONE_PICKUPS`."""
    table = {int(z): int(n) for z, n in paper_demand().items()}
    table.update(SMALL_ZONE_PICKUPS)
    return table


def category_sizes(rows: int, late: int | None = None) -> Categories:
    """Exact category sizes for a month of ``rows`` rows, calibrated to the paper's funnel.

    At the paper's 6,896,317 rows every step of the appendix's funnel is hit exactly. Fewer
    rows shrink the out-of-window category C first, so the calibrated window (and with it the
    exact demand table) survives down to 294,597 rows; below that, every window category is
    scaled down in proportion (C is then empty).

    ``late`` replaces December's holiday rows (36,966) by the clean rows of a month's late days
    (:func:`.plan.late_day_rows`, months other than December); C takes the rest of ``rows``.
    """
    funnel = paper_funnel()
    table = demand_table()
    dirty_total = funnel["manhattan"] - funnel["clean"]
    dirty = dict(zip(DIRT_MIX, largest_remainder(np.array(list(DIRT_MIX.values())), dirty_total).tolist()))
    full = Categories(
        outside_window=funnel["raw"] - funnel["window"],
        not_manhattan=funnel["window"] - funnel["manhattan"],
        dirty=dirty,
        table=table,
        weekend=funnel["before_holiday"] - sum(table.values()),
        holiday=funnel["clean"] - funnel["before_holiday"] if late is None else int(late),
    )
    if rows >= full.window:
        return Categories(rows - full.window, full.not_manhattan, full.dirty, full.table,
                          full.weekend, full.holiday)
    leaves = [full.not_manhattan, full.weekend, full.holiday, *full.dirty.values(), *full.table.values()]
    scaled = largest_remainder(np.array(leaves), rows).tolist()
    nd, nt = len(full.dirty), len(full.table)
    return Categories(
        outside_window=0,
        not_manhattan=scaled[0],
        weekend=scaled[1],
        holiday=scaled[2],
        dirty=dict(zip(full.dirty, scaled[3:3 + nd])),
        table=dict(zip(full.table, scaled[3 + nd:3 + nd + nt])),
    )


# ------------------------------------------------------------------------------- dirt
def apply_dirt(rng: np.random.Generator, cols: dict[str, np.ndarray], kinds: np.ndarray, day: dt.date,
               cal: MonthCalendar = CALIBRATED) -> None:
    """Spoil the rows (of ``day`` in the month ``cal``) where ``kinds`` names a kind of
    :data:`DIRT_MIX` (empty string: clean).

    Each kind breaks one cleaning rule; the total is recomputed where a component changes.
    """
    for kind in DIRT_MIX:
        rows = np.flatnonzero(kinds == kind)
        if len(rows):
            if kind == "outside_month":
                _dirt_outside_month(rng, cols, rows, day, cal)
            else:
                _DIRT[kind](rng, cols, rows, day)


def background_dirt(rng: np.random.Generator, n: int) -> np.ndarray:
    """Kinds of dirt of ``n`` rows that fail the window or Manhattan step anyway ('' for none)."""
    kinds = np.array([k for k in DIRT_MIX if k != "outside_month"])
    share = np.array([DIRT_MIX[k] for k in kinds])
    pick = choice(rng, (np.arange(len(kinds)), share), n)
    return np.where(rng.random(n) < BACKGROUND_DIRT_RATE, kinds[pick], "")


def _dirt_congestion(rng, cols, rows, day):
    cols["congestion_surcharge"][rows] = np.where(rng.random(len(rows)) < CONGESTION_DIRT_ZERO_SHARE,
                                                  0.0, -CONGESTION_SURCHARGE)
    set_total(cols, rows)


def _dirt_passengers(rng, cols, rows, day):
    cols["passenger_count"][rows] = 0.0


def _dirt_trip_time(rng, cols, rows, day):
    u = rng.random(len(rows))
    short = rng.integers(0, CLEAN_DURATION_S[0], len(rows))
    short = np.where(u < TRIP_TIME_NEGATIVE_SHARE, -rng.integers(1, TRIP_TIME_NEGATIVE_MAX_S, len(rows)),
                     short)  # dropoff before pickup
    long = rng.integers(CLEAN_DURATION_S[1] + 1, SECONDS_PER_DAY, len(rows))
    cols["duration_s"][rows] = np.where(u < TRIP_TIME_SHORT_SHARE, short, long)


def _dirt_ratecode(rng, cols, rows, day):
    cols["RatecodeID"][rows] = choice(rng, RATECODE_DIRT, len(rows)).astype(float)


def _dirt_distance(rng, cols, rows, day):
    u = rng.random(len(rows))
    d = cols["trip_distance"][rows]
    zero, negative = DISTANCE_DIRT_CUTS
    cols["trip_distance"][rows] = np.where(u < zero, 0.0, np.where(
        u < negative, -d, np.round(rng.uniform(*LONG_DISTANCE_DIRT_MI), 2)))


def _dirt_mta_tax(rng, cols, rows, day):
    cols["mta_tax"][rows] = np.where(rng.random(len(rows)) < MTA_TAX_DIRT_ZERO_SHARE, 0.0, -MTA_TAX)
    set_total(cols, rows)


def _dirt_fare(rng, cols, rows, day):
    refund = rng.random(len(rows)) < REFUND_SHARE
    fare = cols["fare_amount"][rows]
    cols["fare_amount"][rows] = np.where(refund, -np.maximum(fare, MIN_REFUND), 0.0)
    cols["tip_amount"][rows] = 0.0
    set_total(cols, rows)


def _dirt_nulls(rng, cols, rows, day):
    cols["nulls"][rows] = True


def _dirt_improvement(rng, cols, rows, day):
    cols["improvement_surcharge"][rows] = np.where(rng.random(len(rows)) < IMPROVEMENT_DIRT_ZERO_SHARE,
                                                   0.0, -IMPROVEMENT_SURCHARGE)
    set_total(cols, rows)


def _dirt_outside_month(rng, cols, rows, day, cal: MonthCalendar):
    dates = outside_month_dates(cal)
    pick = choice(rng, (np.arange(len(dates)), np.array(OUTSIDE_MONTH_SHARES)), len(rows))
    cols["day_offset"][rows] = np.array([(d - day).days for d in dates])[pick]


_DIRT = {
    "congestion": _dirt_congestion, "passengers": _dirt_passengers, "trip_time": _dirt_trip_time,
    "ratecode": _dirt_ratecode, "distance": _dirt_distance, "mta_tax": _dirt_mta_tax, "fare": _dirt_fare,
    "nulls": _dirt_nulls, "improvement": _dirt_improvement,  # outside_month: the month's dates (apply_dirt)
}
