"""Writing the month's trips: each day's rows, from the plan, into one TLC-format parquet file.

Rows are made day by day (:func:`day_rows`), in pickup order within a day, and written in row
groups of about a million rows (:func:`write_trips`), the way the TLC's monthly files are laid out.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.samplecity.dates import MonthCalendar
from pipeline.samplecity.demand import ZoneModel
from pipeline.samplecity.funnel import apply_dirt, background_dirt
from pipeline.samplecity.lookup import (
    N_IDS, QUEENS_AIRPORT_SHARES, UNKNOWN, UNKNOWN_SHARES, id_index, id_vector,
)
from pipeline.samplecity.paper import WINDOW_HOUR, paper_distance_table
from pipeline.samplecity.plan import MonthPlan, outside_window_extra_spec
from pipeline.samplecity.profile import weekday_weights
from pipeline.samplecity.trips import base_trips, choice

#: Relative pickups per hour of day outside the window (hour 8 never drawn): weekdays, weekends
#: (synthetic shapes: a night trough, a morning rise on weekdays, an evening peak). Weekdays'
#: Manhattan pickups follow the measured profile instead (:mod:`.profile`); the weekday shape is
#: that of the rows from the other boroughs, the airports and the unknown zones.
HOURLY_WEEKDAY = np.array([2.2, 1.3, 0.9, 0.6, 0.6, 0.8, 2.1, 3.9, 0.0, 4.6, 4.5, 4.6, 4.9, 4.9, 5.0,
                           5.1, 4.5, 5.2, 6.1, 6.3, 5.7, 5.4, 5.2, 3.9])
HOURLY_WEEKEND = np.array([4.0, 3.2, 2.4, 1.7, 1.1, 0.8, 0.8, 1.2, 0.0, 2.6, 3.5, 4.2, 4.6, 4.8, 4.8,
                           4.8, 4.6, 4.9, 5.2, 5.1, 4.6, 4.4, 4.5, 4.2])
# Christmas (:attr:`.dates.MonthCalendar.christmas`) is a weekday with the weekend's hourly profile.

#: Pickups of rows outside the window: Manhattan, the Queens airports, the other boroughs and
#: the unknown zones (synthetic shares, Manhattan dominating as for yellow cabs).
PICKUP_MIX = {"manhattan": 0.875, "airport": 0.045, "outer": 0.075, "unknown": 0.005}
#: The window rows that fail the Manhattan step: from Manhattan out, into Manhattan, between
#: other boroughs, and with an unknown zone at one end (synthetic shares).
NOT_MANHATTAN_MIX = {"from_manhattan": 0.55, "to_manhattan": 0.25, "outer": 0.15, "unknown": 0.05}
#: Of the rows with an unknown zone, the share where it is the pickup (else the dropoff).
UNKNOWN_PICKUP_SHARE = 0.5
WINDOW_START_S = WINDOW_HOUR * 3600
#: Zone 236 on 20 December: two lulls (seconds after 08:00) with no pickups, the long gaps the
#: paper sees in that day's interarrival times.
DEC20_LULLS_236 = ((1080, 1320), (2460, 2700))
LULL_ZONE = 236
#: Slopes smaller than this count as a flat rate (avoids dividing by zero in the inverse CDF).
FLAT_SLOPE = 1e-9

#: The TLC's money columns, in file order (total_amount before congestion_surcharge, as in the
#: TLC's 2019 files; their last column, airport_fee, is all null in 2019).
MONEY_COLUMNS = ("fare_amount", "extra", "mta_tax", "tip_amount", "tolls_amount", "improvement_surcharge",
                 "total_amount", "congestion_surcharge")
#: Rows per parquet row group (about a million, as in the TLC's files).
ROW_GROUP_ROWS = 1 << 20


# --------------------------------------------------------------------------- one day
def _sample_ids(rng: np.random.Generator, weights: np.ndarray, n: int) -> np.ndarray:
    c = np.cumsum(weights)
    return (np.searchsorted(c / c[-1], rng.random(n), side="right").clip(0, N_IDS - 1) + 1).astype(np.int64)


def _pickup_parts(zm: ZoneModel) -> dict[str, np.ndarray]:
    """Pickup probabilities per LocationID within each part of :data:`PICKUP_MIX`."""
    man = np.where(zm.manhattan, zm.weight, 0.0)
    outer = np.where(~zm.manhattan, zm.weight, 0.0)
    outer[id_index(UNKNOWN)] = 0.0
    airport = id_vector(QUEENS_AIRPORT_SHARES)
    unknown = id_vector(UNKNOWN_SHARES)
    return {"manhattan": man / man.sum(), "airport": airport, "outer": outer / outer.sum(),
            "unknown": unknown}


def _pickups(rng: np.random.Generator, zm: ZoneModel, n: int, where: str) -> np.ndarray:
    """Pickup LocationIDs: 'manhattan', 'outer' (other boroughs and airports) or 'any'."""
    parts = _pickup_parts(zm)
    if where == "manhattan":
        return _sample_ids(rng, parts["manhattan"], n)
    mix = dict(PICKUP_MIX)
    if where == "outer":
        mix = {"airport": mix["airport"], "outer": mix["outer"]}
    w = sum(share * parts[k] for k, share in mix.items())
    return _sample_ids(rng, w, n)


def _weekday_outside_cells(zm: ZoneModel) -> np.ndarray:
    """Cumulative probabilities of the (LocationID, hour) cells of a weekday's out-of-window row
    (flattened, ID-major): Manhattan by the measured profile (:mod:`.profile`), the rest of
    :data:`PICKUP_MIX` at the synthetic :data:`HOURLY_WEEKDAY`."""
    parts = _pickup_parts(zm)
    others = sum(share * parts[k] for k, share in PICKUP_MIX.items() if k != "manhattan")
    morning = np.where(zm.manhattan, zm.weight, 0.0)
    w = weekday_weights(PICKUP_MIX["manhattan"], morning, others, HOURLY_WEEKDAY).ravel()
    return np.cumsum(w) / w.sum()


def _outside_rows(rng: np.random.Generator, zm: ZoneModel, n: int, day: dt.date,
                  cal: MonthCalendar) -> tuple[np.ndarray, np.ndarray]:
    """Pickup LocationIDs and hours of ``day``'s ``n`` out-of-window rows."""
    if not cal.contains(day):  # stray dates: all in one hour
        hour = np.full(n, outside_window_extra_spec(cal)[day][1])
        return _pickups(rng, zm, n, "any"), hour
    if day.weekday() >= 5 or day == cal.christmas:  # the synthetic weekend day, every zone alike
        hour = choice(rng, (np.arange(24), HOURLY_WEEKEND), n)
        return _pickups(rng, zm, n, "any"), hour
    cell = np.searchsorted(_weekday_outside_cells(zm), rng.random(n), side="right").clip(0, N_IDS * 24 - 1)
    return (cell // 24 + 1).astype(np.int64), (cell % 24).astype(np.int64)


def _uniform_window_seconds(rng: np.random.Generator, n: int) -> np.ndarray:
    return WINDOW_START_S + rng.integers(0, 3600, n)


def _ramp_seconds(rng: np.random.Generator, slope: np.ndarray) -> np.ndarray:
    """Pickup seconds for a rate 1 + a (x - 1/2) on the hour x in [0, 1) (inverse CDF), truncated."""
    u = rng.random(len(slope))
    a = np.where(np.abs(slope) < FLAT_SLOPE, FLAT_SLOPE, slope)
    b = 1 - a / 2
    x = (-b + np.sqrt(b * b + 2 * a * u)) / a
    return WINDOW_START_S + np.minimum(np.floor(3600 * np.clip(x, 0.0, 1.0)), 3599).astype(np.int64)


def _lull_seconds(rng: np.random.Generator, n: int, lulls) -> np.ndarray:
    """Uniform pickup seconds in the hour except in the ``lulls`` (start, end) intervals."""
    x = rng.uniform(0, 3600 - sum(e - s for s, e in lulls), n)
    for s, e in sorted(lulls):
        x = np.where(x >= s, x + (e - s), x)
    return WINDOW_START_S + np.floor(x).astype(np.int64)


def _table_rows(rng, plan: MonthPlan, day: dt.date):
    k = plan.cal.table_days.index(day)
    zones = np.array(sorted(plan.table))
    counts = np.array([plan.table[z][k] for z in zones])
    pu = np.repeat(zones, counts)
    do = np.concatenate([plan.dropoffs[z][k] for z in zones]).astype(np.int64)
    slope = np.repeat([plan.ramp[z][k] for z in zones], counts)
    second = _ramp_seconds(rng, slope)
    if day == plan.cal.dec20:
        lull = pu == LULL_ZONE
        second[lull] = _lull_seconds(rng, int(lull.sum()), DEC20_LULLS_236)
    return pu, do, second


def _not_manhattan(rng, zm: ZoneModel, n: int) -> tuple[np.ndarray, np.ndarray]:
    kind = choice(rng, (np.arange(len(NOT_MANHATTAN_MIX)), np.array(list(NOT_MANHATTAN_MIX.values()))), n)
    pu = np.empty(n, np.int64)
    do = np.empty(n, np.int64)
    m = kind == 0
    pu[m] = _pickups(rng, zm, int(m.sum()), "manhattan")
    do[m] = zm.sample_destinations(zm.away_cdf, pu[m], rng)
    m = kind == 1
    pu[m] = _pickups(rng, zm, int(m.sum()), "outer")
    do[m] = zm.sample_destinations(zm.am_cdf, pu[m], rng)
    m = kind == 2
    pu[m] = _pickups(rng, zm, int(m.sum()), "outer")
    do[m] = zm.sample_destinations(zm.away_cdf, pu[m], rng)
    m = kind == 3
    nv, na = UNKNOWN
    unknown = np.where(rng.random(int(m.sum())) < UNKNOWN_SHARES[nv], nv, na)
    half = rng.random(int(m.sum())) < UNKNOWN_PICKUP_SHARE
    other = _pickups(rng, zm, int(m.sum()), "manhattan")
    pu[m] = np.where(half, unknown, other)
    do[m] = np.where(half, zm.sample_destinations(zm.day_cdf, unknown, rng), unknown)
    return pu, do


def day_rows(seed: np.random.SeedSequence, zm: ZoneModel, plan: MonthPlan, day: dt.date) -> dict[str, np.ndarray]:
    """All rows whose (undirtied) pickup falls on ``day``, in pickup order ({} if none).

    The window's rows and the other rows draw on separate streams spawned from ``seed``, so the
    window of a month does not depend on how many out-of-window rows it has.
    """
    cal = plan.cal
    rng, rng_outside = (np.random.default_rng(s) for s in seed.spawn(2))
    groups: list[dict[str, np.ndarray]] = []
    category: list[np.ndarray] = []

    def add(pu, do, second, kinds, label, rng=rng):
        cols = base_trips(rng, zm, day, pu, do, second)
        apply_dirt(rng, cols, kinds, day, cal)
        groups.append(cols)
        category.append(np.full(len(pu), label, dtype="<U12"))

    inside = cal.contains(day)
    if day in cal.table_days:
        pu, do, second = _table_rows(rng, plan, day)
        add(pu, do, second, np.full(len(pu), ""), "table")
    for days, counts, label in ((cal.weekend_days, plan.weekend, "weekend"),
                                (cal.late_days, plan.holiday, "holiday" if cal.december else "late")):
        if day in days:
            n = int(counts[days.index(day)])
            pu = _pickups(rng, zm, n, "manhattan")
            add(pu, zm.sample_destinations(zm.am_cdf, pu, rng), _uniform_window_seconds(rng, n),
                np.full(n, ""), label)
    if inside:
        i = cal.day_index(day)
        kinds = np.concatenate([np.full(int(c[i]), k) for k, c in plan.dirty.items()])
        pu = _pickups(rng, zm, len(kinds), "manhattan")
        add(pu, zm.sample_destinations(zm.am_cdf, pu, rng), _uniform_window_seconds(rng, len(kinds)), kinds, "dirty")
        n = int(plan.not_manhattan[i])
        pu, do = _not_manhattan(rng, zm, n)
        add(pu, do, _uniform_window_seconds(rng, n), background_dirt(rng, n), "not_manhattan")
    n = int(plan.outside_window[cal.day_index(day)]) if inside else plan.outside_window_extra.get(day, 0)
    if n:
        r = rng_outside
        pu, hour = _outside_rows(r, zm, n, day, cal)
        add(pu, zm.sample_destinations(zm.day_cdf, pu, r), hour * 3600 + r.integers(0, 3600, n),
            background_dirt(r, n), "outside", rng=r)
    if not groups:
        return {}
    cols = {k: np.concatenate([g[k] for g in groups]) for k in groups[0]}
    cols["category"] = np.concatenate(category)
    # Rows moved to another date (dirt) stay filed among this day's rows, as in TLC files.
    order = np.argsort(cols["pickup_s"], kind="stable")
    return {k: v[order] for k, v in cols.items()}


# ------------------------------------------------------------------------ the parquet
def trips_schema():
    """The TLC's 2019 yellow-taxi columns and types."""
    import pyarrow as pa

    money = [(c, pa.float64()) for c in (*MONEY_COLUMNS, "airport_fee")]
    return pa.schema([
        ("VendorID", pa.int64()),
        ("tpep_pickup_datetime", pa.timestamp("us")),
        ("tpep_dropoff_datetime", pa.timestamp("us")),
        ("passenger_count", pa.float64()),
        ("trip_distance", pa.float64()),
        ("RatecodeID", pa.float64()),
        ("store_and_fwd_flag", pa.string()),
        ("PULocationID", pa.int64()),
        ("DOLocationID", pa.int64()),
        ("payment_type", pa.int64()),
        *money,
    ])


def _epoch_us(day: dt.date) -> int:
    return (day - dt.date(1970, 1, 1)).days * 86_400_000_000


def to_arrow(cols: dict[str, np.ndarray], day: dt.date):
    """The TLC columns of a day's rows as an Arrow table (nulls where the 'nulls' dirt is)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    null = cols["nulls"]
    mask = null if null.any() else None
    pick = _epoch_us(day) + (cols["day_offset"] * 86_400 + cols["pickup_s"]) * 1_000_000
    drop = pick + cols["duration_s"] * 1_000_000
    flag = pc.if_else(pa.array(cols["store_and_fwd_flag"], mask=mask), "Y", "N")
    arrays = [
        pa.array(cols["VendorID"], mask=mask),
        pa.array(pick.view("datetime64[us]")),
        pa.array(drop.view("datetime64[us]")),
        pa.array(cols["passenger_count"], mask=mask),
        pa.array(cols["trip_distance"]),
        pa.array(cols["RatecodeID"], mask=mask),
        flag,
        pa.array(cols["PULocationID"]),
        pa.array(cols["DOLocationID"]),
        pa.array(cols["payment_type"], mask=mask),
    ]
    for c in MONEY_COLUMNS:
        arrays.append(pa.array(cols[c]))
    arrays.append(pa.nulls(len(pick), pa.float64()))
    return pa.Table.from_arrays(arrays, schema=trips_schema())


def calendar(cal: MonthCalendar) -> list[dt.date]:
    """Days in file order: the eve of the month, the month (with the 2008/2009 strays filed after
    its 15th), then the first day of the next month (New Year's Day for December)."""
    return cal.file_order()


@dataclass(frozen=True)
class Edition:
    """Another layout of the month's records: its Arrow schema, and a day's rows as a table of it
    (``table(cols, day, day_seed)``, ``day_seed`` the day's SeedSequence)."""

    schema: object
    table: Callable


@dataclass
class TripFacts:
    rows: int = 0
    top20_trips: int = 0        # table rows between distinct top-20 zones
    intrazonal_table: int = 0   # table rows with pickup zone == dropoff zone
    table_rows: int = 0
    by_category: dict | None = None


def write_trips(path: Path, zm: ZoneModel, plan: MonthPlan, seed: np.random.SeedSequence,
                edition: Edition | None = None) -> TripFacts:
    """Generate the month day by day (one spawned stream per day) and write ~1M-row row groups.

    ``edition`` turns each day's rows into another layout's records (the HVFHV edition,
    :mod:`.hvfhv`); by default they are the TLC's yellow-taxi records (:func:`to_arrow`).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    ids, _ = paper_distance_table()
    facts = TripFacts(by_category={})
    buffer: list = []
    buffered = 0
    schema = trips_schema() if edition is None else edition.schema
    with pq.ParquetWriter(path, schema, compression="snappy") as writer:
        days = calendar(plan.cal)
        for day, day_seed in zip(days, seed.spawn(len(days))):
            cols = day_rows(day_seed, zm, plan, day)
            if not cols:
                continue
            n = len(cols["pickup_s"])
            _count(facts, cols, ids)
            buffer.append(to_arrow(cols, day) if edition is None else edition.table(cols, day, day_seed))
            buffered += n
            while buffered >= ROW_GROUP_ROWS:
                table = pa.concat_tables(buffer)
                writer.write_table(table.slice(0, ROW_GROUP_ROWS), row_group_size=ROW_GROUP_ROWS)
                rest = table.slice(ROW_GROUP_ROWS)
                buffer, buffered = [rest], len(rest)
        if buffered:
            writer.write_table(pa.concat_tables(buffer), row_group_size=ROW_GROUP_ROWS)
    return facts


def _count(facts: TripFacts, cols: dict[str, np.ndarray], top_ids: list[int]) -> None:
    facts.rows += len(cols["pickup_s"])
    for label in np.unique(cols["category"]):
        facts.by_category[str(label)] = facts.by_category.get(str(label), 0) + int((cols["category"] == label).sum())
    t = cols["category"] == "table"
    pu, do = cols["PULocationID"][t], cols["DOLocationID"][t]
    facts.table_rows += int(t.sum())
    facts.intrazonal_table += int((pu == do).sum())
    facts.top20_trips += int((np.isin(pu, top_ids) & np.isin(do, top_ids) & (pu != do)).sum())
