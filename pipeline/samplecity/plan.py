"""The month plan: the exact category sizes of :mod:`~pipeline.samplecity.funnel` spread over the month.

The month is December 2019 unless another is asked for; its days and what each carries are a
:class:`~pipeline.samplecity.dates.MonthCalendar` (:attr:`MonthPlan.cal`).

Window rows follow a weekly pattern with quieter weekends and holidays, as the appendix's
histogram of trips per date describes ("a weekly pattern is observed for the first three weeks
... the number of trips are reduced significantly during the weekend"); the per-zone weekday
counts wander from day to day the more the smaller the zone ("the mean interarrival time for
each day has a larger deviation" for medium and low demand, appendix). Each zone's weekday rows
take the dropoffs of its row of the morning pattern (:meth:`.demand.ZoneModel.table_counts`),
shuffled over its rows of the table days (15 in December), so the month's totals per pair are exact.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np

from pipeline.samplecity.dates import CALIBRATED, STRAY_DAYS, MonthCalendar
from pipeline.samplecity.funnel import Categories, largest_remainder
from pipeline.samplecity.lookup import N_IDS
from pipeline.samplecity.paper import HOLIDAY_CUTOFF as PAPER_HOLIDAY_CUTOFF

#: Relative volume of the window on each day (clean rows): the table's weekdays (Monday a little
#: lower, Friday 20 December thinner before the holidays), the weekend days and 22-31 December.
TABLE_DAY_FACTOR = {0: 0.95, 1: 1.03, 2: 1.03, 3: 1.03, 4: 0.97}
DEC20_FACTOR = 0.9
WEEKEND_FACTOR = {5: 1.2, 6: 0.8}
HOLIDAY_FACTOR = (0.5, 1.3, 1.0, 0.35, 1.0, 1.0, 0.6, 0.5, 1.1, 1.0)  # 22 ... 31 December
#: Zone-day rate factor exp(s N(0, 1)) with s = DAY_RATE_SPREAD / sqrt(pickups per day): small
#: zones' day means wander more. Zones with under one pickup a day count as one.
DAY_RATE_SPREAD = 0.9
MIN_PICKUPS_PER_DAY = 1.0
#: Within the hour a zone-day's rate is 1 + a (t - 1/2), a uniform in +-min(RAMP_MAX,
#: RAMP_SCALE / sqrt(pickups per day)): busy zones keep a nearly constant rate (the paper's
#: constant-rate assumption holds for them), small ones drift.
RAMP_MAX = 0.9
RAMP_SCALE = 6.0
#: Added to every day's clean window rows when spreading the dirty and non-Manhattan window rows,
#: so days without clean rows still get some.
WINDOW_DAY_PSEUDOCOUNT = 1.0

#: Relative volume of each day outside the window (the holidays are quieter; December's own days
#: in :data:`.dates.DECEMBER_VOLUME`).
DAY_VOLUME = {5: 0.98, 6: 0.88}  # Saturday, Sunday; weekdays 1.0
LATE_DECEMBER_VOLUME = 0.78

#: Out-of-window rows dated outside the month (first and last rows of real monthly files, and the
#: strays years away): (rows, hour of their pickups) on the eve of the month, the first day of the
#: next one, and the two strays.
EVE_EXTRA, NEXT_EXTRA = (14, 23), (9, 0)
STRAY_EXTRA = {STRAY_DAYS[0]: (2, 23), STRAY_DAYS[1]: (1, 0)}
#: Only months with at least this many out-of-window rows per such stray row get them.
EXTRA_MIN_RATIO = 100


def outside_window_extra_spec(cal: MonthCalendar) -> dict[dt.date, tuple[int, int]]:
    """Out-of-window rows dated outside the month ``cal``: date -> (rows, hour of their pickups)."""
    return {cal.eve: EVE_EXTRA, cal.next_start: NEXT_EXTRA, **STRAY_EXTRA}


def _table_day_weights(cal: MonthCalendar) -> np.ndarray:
    return np.array([DEC20_FACTOR if d == cal.dec20 else TABLE_DAY_FACTOR[d.weekday()] for d in cal.table_days])


def late_day_rows(cal: MonthCalendar, table: int, weekend: int) -> np.ndarray:
    """Expected clean window rows on each late day of a month other than December: the first three
    weeks' rates, ``table`` rows over its table days and ``weekend`` over its weekend days, each day
    weighted by its day of the week as those are (:data:`TABLE_DAY_FACTOR`, :data:`WEEKEND_FACTOR`)."""
    per_weekday = table / _table_day_weights(cal).sum()
    per_weekend = weekend / sum(WEEKEND_FACTOR[d.weekday()] for d in cal.weekend_days)
    return np.array([per_weekday * TABLE_DAY_FACTOR[d.weekday()] if d.weekday() < 5
                     else per_weekend * WEEKEND_FACTOR[d.weekday()] for d in cal.late_days])


@dataclass
class MonthPlan:
    """Which rows fall on which day: exact category sizes spread over the calendar."""

    table: dict[int, np.ndarray]            # zone -> pickups on each of cal.table_days
    dropoffs: dict[int, list[np.ndarray]]   # zone -> dropoff LocationIDs of its pickups, per table day
    ramp: dict[int, np.ndarray]             # zone -> within-hour rate slope on each table day
    weekend: np.ndarray                     # clean rows on each of cal.weekend_days
    holiday: np.ndarray                     # clean rows on each of cal.late_days (December: the holidays)
    dirty: dict[str, np.ndarray]            # kind -> rows on each day of the month
    not_manhattan: np.ndarray               # rows on each day of the month
    outside_window: np.ndarray              # rows on each day of the month
    outside_window_extra: dict[dt.date, int]  # out-of-window rows dated outside the month
    cal: MonthCalendar = CALIBRATED         # the month


def plan_month(cats: Categories, dropoff_counts: dict[int, np.ndarray],
               rng: np.random.Generator, cal: MonthCalendar = CALIBRATED) -> MonthPlan:
    """Spread the categories over the days of the month ``cal`` (December 2019 by default).

    Per-zone weekday counts: a multinomial over the table days with probabilities proportional to
    the day's factor times a zone-day rate factor exp(s * N(0,1)) (:data:`DAY_RATE_SPREAD`).
    Within the hour the rate of a zone-day ramps linearly (:data:`RAMP_MAX`, :data:`RAMP_SCALE`).
    ``dropoff_counts`` (zone -> trips to each LocationID, summing to the zone's table rows) are
    dealt out over the zone's rows in a random order.
    """
    base = _table_day_weights(cal)
    n_table = len(cal.table_days)
    table, ramp = {}, {}
    for z, total in cats.table.items():
        per_day = max(total / n_table, MIN_PICKUPS_PER_DAY)
        s = DAY_RATE_SPREAD / np.sqrt(per_day)
        p = base * np.exp(s * rng.standard_normal(n_table))
        table[z] = rng.multinomial(total, p / p.sum())
        slope = min(RAMP_MAX, RAMP_SCALE / np.sqrt(per_day))
        ramp[z] = rng.uniform(-slope, slope, n_table)
    dropoffs = {}
    for z, per_day in table.items():
        if dropoff_counts[z].sum() != per_day.sum():
            raise RuntimeError(f"sample city: zone {z} has {per_day.sum()} table rows but "
                               f"{dropoff_counts[z].sum()} dropoffs")
        shuffled = rng.permutation(np.repeat(np.arange(1, N_IDS + 1), dropoff_counts[z]))
        dropoffs[z] = np.split(shuffled, np.cumsum(per_day)[:-1])
    weekend = largest_remainder(np.array([WEEKEND_FACTOR[d.weekday()] for d in cal.weekend_days]), cats.weekend)
    late_shares = (np.array(HOLIDAY_FACTOR) if cal.december
                   else late_day_rows(cal, sum(cats.table.values()), cats.weekend))
    holiday = largest_remainder(late_shares, cats.holiday)
    clean_by_day = np.zeros(cal.n_days)
    clean_by_day[[cal.day_index(d) for d in cal.table_days]] = sum(table.values())
    clean_by_day[[cal.day_index(d) for d in cal.weekend_days]] = weekend
    clean_by_day[[cal.day_index(d) for d in cal.late_days]] = holiday
    window_p = (clean_by_day + WINDOW_DAY_PSEUDOCOUNT) / (clean_by_day + WINDOW_DAY_PSEUDOCOUNT).sum()
    dirty = {k: rng.multinomial(n, window_p) for k, n in cats.dirty.items()}
    not_manhattan = rng.multinomial(cats.not_manhattan, window_p)
    extra = _outside_window_extra(cats.outside_window, cal)
    volume = np.array([_day_volume(d, cal) for d in cal.days])
    outside = rng.multinomial(cats.outside_window - sum(extra.values()), volume / volume.sum())
    return MonthPlan(table, dropoffs, ramp, weekend, holiday, dirty, not_manhattan, outside, extra, cal)


def _day_volume(d: dt.date, cal: MonthCalendar) -> float:
    special = cal.special_volume
    if d in special:
        return special[d]
    v = DAY_VOLUME.get(d.weekday(), 1.0)
    return v * (LATE_DECEMBER_VOLUME if cal.december and d in cal.late_days else 1.0)


def _outside_window_extra(outside_window: int, cal: MonthCalendar) -> dict[dt.date, int]:
    extra = {d: n for d, (n, _) in outside_window_extra_spec(cal).items()}
    return extra if outside_window >= EXTRA_MIN_RATIO * sum(extra.values()) else {}


def expected_funnel(cats: Categories, plan: MonthPlan, cutoff: dt.date = PAPER_HOLIDAY_CUTOFF) -> dict[str, int]:
    """Rows left after each of the pipeline's cleaning steps, with the paper's holiday cut-off (clean rows
    dated before ``cutoff``; ``weekdays``: those of them on Monday to Friday)."""
    cal = plan.cal
    by_day = [(d, int(sum(plan.table[z][k] for z in plan.table))) for k, d in enumerate(cal.table_days)]
    by_day += list(zip(cal.weekend_days, plan.weekend.tolist())) + list(zip(cal.late_days, plan.holiday.tolist()))
    before = [(d, n) for d, n in by_day if d < cutoff]
    return {**{k: v for k, v in cats.funnel().items() if k in ("raw", "window", "manhattan", "clean")},
            "before_holiday": sum(n for _, n in before),
            "weekdays": sum(n for d, n in before if d.weekday() < 5)}
