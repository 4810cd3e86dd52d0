"""Clean trip records: distance, duration, fare and surcharges of each row, as the TLC records them.

Every record :func:`base_trips` makes passes all of the appendix's cleaning rules; the dirt of
:mod:`pipeline.samplecity.funnel` then spoils chosen rows. Fares and surcharges are the TLC's
2019 yellow-cab rates; the other numbers are synthetic choices, and tests/test_samplecity.py
checks that clean morning trips come out plausible (median speed 6-10 mph, mean 1.2-2.8 mi).
"""

from __future__ import annotations

import datetime as dt
from typing import TYPE_CHECKING

import numpy as np

from pipeline.samplecity.lookup import EWR, JFK, QUEENS_AIRPORTS

if TYPE_CHECKING:
    from pipeline.samplecity.demand import ZoneModel

#: The appendix's cleaning bounds that clean rows are drawn inside: trip distance (miles) and
#: trip time (seconds, 1 minute to 2 hours).
CLEAN_DISTANCE_MI = (0.1, 20.0)
CLEAN_DURATION_S = (60, 7200)

PASSENGERS = (np.array([1, 2, 3, 4, 5, 6]), np.array([0.757, 0.131, 0.038, 0.013, 0.037, 0.024]))
#: payment_type (TLC data dictionary: 1 card, 2 cash, 3 no charge, 4 dispute) and shares.
PAYMENT = (np.array([1, 2, 3, 4]), np.array([0.79, 0.20, 0.007, 0.003]))
PAYMENT_CARD = 1
VENDOR_2_SHARE = 0.66
#: Share of vendor 1's trips stored and forwarded (flag "Y").
STORE_AND_FWD_SHARE = 0.02

DETOUR = 1.3                 # street distance / great-circle distance between zone centroids
DISTANCE_NOISE_SIGMA = 0.25  # lognormal noise of the street distance
MORNING_SPEED_MPH = 8.0      # median door-to-door speed in the 8-9 AM window
#: Median door-to-door speed (mph) by hour of day: slow rush hours, fast nights.
HOURLY_SPEED_MPH = np.array([13, 14, 15, 15, 15, 14, 11, 9, MORNING_SPEED_MPH, 8.3, 8.8, 8.8, 8.6, 8.6,
                             8.4, 8.0, 7.8, 8.0, 8.5, 9.5, 10.5, 11, 11.5, 12], dtype=float)
#: Long trips are faster (highways): speed x (1 + LONG_TRIP_SPEEDUP (1 - exp(-d / LONG_TRIP_MI))).
LONG_TRIP_SPEEDUP = 0.6
LONG_TRIP_MI = 6
SPEED_NOISE_SIGMA = 0.3      # lognormal noise of a trip's speed
#: Seconds added to every trip, uniform in this range (getting in and out, paying).
PICKUP_OVERHEAD_S = (20, 90)

#: RatecodeID (TLC data dictionary): 1 standard, 2 JFK, 3 Newark.
RATE_STANDARD, RATE_JFK, RATE_NEWARK = 1.0, 2.0, 3.0
#: Share of JFK-Manhattan trips on the flat fare (synthetic; the rest are metered).
JFK_FLAT_SHARE = 0.85
#: TLC 2019 meter: $2.50 on entry, 50 cents per fifth of a mile; the TLC also charges 50 cents a
#: minute while slow or stopped, which this approximates as 25 cents for every minute.
METER_FLAG_DROP = 2.5
METER_PER_MILE = 2.5
METER_PER_MINUTE = 0.25
JFK_FLAT_FARE = 52.0         # TLC 2019: flat fare between JFK and Manhattan
#: Fixed part of a Newark fare, plus the per-mile rate (synthetic: the TLC's 2019 rule is the
#: metered fare plus a $17.50 Newark surcharge; the TLC's rule would change every sample month's bytes).
NEWARK_BASE = 20
#: TLC 2019 "extra": 50 cents overnight (20:00-06:00), $1 on weekdays 16:00-20:00.
OVERNIGHT_SURCHARGE, OVERNIGHT_FROM, OVERNIGHT_UNTIL = 0.5, 20, 6
RUSH_SURCHARGE, RUSH_FROM = 1.0, 16
#: Tips of card payments: rate ~ N(mean, sd) clipped to [0, max], none on a share of trips.
TIP_RATE_MEAN, TIP_RATE_SD, TIP_RATE_MAX = 0.22, 0.07, 0.6
NO_TIP_SHARE = 0.08
#: Tolls of airport trips: the 2019 E-ZPass toll of the MTA tunnels and bridges, on a share of them.
TOLL = 6.12
AIRPORT_TOLL_SHARE = 0.45
#: Mandated surcharges (TLC 2019), which the appendix's cleaning requires exactly: MTA tax,
#: improvement surcharge, and the congestion surcharge of trips to, from or in Manhattan.
MTA_TAX = 0.5
IMPROVEMENT_SURCHARGE = 0.3
CONGESTION_SURCHARGE = 2.5

#: The parts of total_amount, in the order they are summed.
TOTAL_PARTS = ("fare_amount", "extra", "mta_tax", "tip_amount", "tolls_amount", "improvement_surcharge",
               "congestion_surcharge")


def choice(rng: np.random.Generator, spec: tuple[np.ndarray, np.ndarray], n: int) -> np.ndarray:
    """``n`` draws of ``values`` with weights ``p`` (``spec = (values, p)``), by inverse CDF."""
    values, p = spec
    return values[np.searchsorted(np.cumsum(p) / np.sum(p), rng.random(n), side="right").clip(0, len(values) - 1)]


def _to_50_cents(x):
    """The meter counts in 50 cents."""
    return np.round(2 * x) / 2


def base_trips(rng: np.random.Generator, zm: ZoneModel, day: dt.date, pu: np.ndarray, do: np.ndarray,
               second: np.ndarray) -> dict[str, np.ndarray]:
    """Clean trip records for pickups at ``second`` (of ``day``) from ``pu`` to ``do``.

    Street distance is about :data:`DETOUR` x the great-circle distance between the zones'
    centroids (lognormal noise); speed is lognormal around an hourly median (8 mph in the morning
    rush, faster for long trips); the fare follows the 2019 meter, rounded to 50 cents;
    surcharges are the mandated ones; card payments tip about 22%. Every record passes all of
    the appendix's cleaning rules.
    """
    n = len(pu)
    hour = second // 3600
    gc = zm.dist[pu - 1, do - 1]
    noise = rng.lognormal(0.0, DISTANCE_NOISE_SIGMA, n)
    distance = np.round(np.clip(DETOUR * gc * noise, *CLEAN_DISTANCE_MI), 2)
    speed = (HOURLY_SPEED_MPH[hour] * (1 + LONG_TRIP_SPEEDUP * (1 - np.exp(-distance / LONG_TRIP_MI)))
             * rng.lognormal(0.0, SPEED_NOISE_SIGMA, n))
    duration = np.clip(np.round(3600 * distance / speed + rng.uniform(*PICKUP_OVERHEAD_S, n)),
                       *CLEAN_DURATION_S).astype(np.int64)
    airport = np.isin(pu, QUEENS_AIRPORTS) | np.isin(do, QUEENS_AIRPORTS)
    jfk_manhattan = ((pu == JFK) & zm.manhattan[do - 1]) | ((do == JFK) & zm.manhattan[pu - 1])
    ratecode = np.where(jfk_manhattan & (rng.random(n) < JFK_FLAT_SHARE), RATE_JFK, RATE_STANDARD)
    ratecode[(pu == EWR) | (do == EWR)] = RATE_NEWARK
    fare = np.maximum(METER_FLAG_DROP, _to_50_cents(METER_FLAG_DROP + METER_PER_MILE * distance
                                                    + METER_PER_MINUTE * duration / 60))
    fare = np.where(ratecode == RATE_JFK, JFK_FLAT_FARE, fare)
    fare = np.where(ratecode == RATE_NEWARK, _to_50_cents(NEWARK_BASE + METER_PER_MILE * distance), fare)
    weekday = day.weekday() < 5
    extra = np.where((hour >= OVERNIGHT_FROM) | (hour < OVERNIGHT_UNTIL), OVERNIGHT_SURCHARGE,
                     np.where(weekday & (hour >= RUSH_FROM), RUSH_SURCHARGE, 0.0))
    payment = choice(rng, PAYMENT, n)
    tip_rate = (np.clip(rng.normal(TIP_RATE_MEAN, TIP_RATE_SD, n), 0.0, TIP_RATE_MAX)
                * (rng.random(n) > NO_TIP_SHARE))
    tip = np.where(payment == PAYMENT_CARD, np.round(tip_rate * (fare + extra), 2), 0.0)
    tolls = np.where(airport & (rng.random(n) < AIRPORT_TOLL_SHARE), TOLL, 0.0)
    in_manhattan = zm.manhattan[pu - 1] | zm.manhattan[do - 1]
    congestion = np.where(in_manhattan, CONGESTION_SURCHARGE, 0.0)
    vendor = np.where(rng.random(n) < VENDOR_2_SHARE, 2, 1).astype(np.int64)
    cols = {
        "VendorID": vendor,
        "pickup_s": second.astype(np.int64),
        "duration_s": duration,
        "passenger_count": choice(rng, PASSENGERS, n).astype(float),
        "trip_distance": distance,
        "RatecodeID": ratecode,
        "store_and_fwd_flag": (vendor == 1) & (rng.random(n) < STORE_AND_FWD_SHARE),
        "PULocationID": pu.astype(np.int64),
        "DOLocationID": do.astype(np.int64),
        "payment_type": payment.astype(np.int64),
        "fare_amount": fare,
        "extra": extra,
        "mta_tax": np.full(n, MTA_TAX),
        "tip_amount": tip,
        "tolls_amount": tolls,
        "improvement_surcharge": np.full(n, IMPROVEMENT_SURCHARGE),
        "congestion_surcharge": congestion,
        "nulls": np.zeros(n, bool),
        "day_offset": np.zeros(n, np.int64),  # days from ``day`` (dirt: pickups outside the month)
    }
    set_total(cols)
    return cols


def set_total(cols: dict[str, np.ndarray], rows=slice(None)) -> None:
    """(Re)compute total_amount of ``rows`` from its parts."""
    total = sum(cols[p][rows] for p in TOTAL_PARTS)
    if "total_amount" not in cols:
        cols["total_amount"] = np.zeros(len(cols["fare_amount"]))
    cols["total_amount"][rows] = np.round(total, 2)
