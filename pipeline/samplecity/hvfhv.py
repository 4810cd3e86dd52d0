"""The sample city's High Volume FHV edition: the yellow sample city's trips as ridehailing requests.

``data.service: fhvhv`` with ``data.source: sample`` writes a month in the TLC's republished 24-column
HVFHV layout (:data:`pipeline.fhvhv.COLUMNS`). It is **synthetic**, and it is not a second city: its
requests are the yellow sample month's pickups, drawn by the same plan, the same zones, the same
origin-destination pattern (the paper's published counts at 8-9 AM, the gravity model elsewhere) and
the same hour-of-day profile (:func:`.month.day_rows`), at the row count ``data.sample_rows_fhvhv``.
Below the paper's window (294,597 rows) every category shrinks in proportion, as for yellow; above it
the extra rows are outside the window, so the 8-9 AM requests of the default HVFHV month are exactly
the yellow month's 8-9 AM pickups.

What a yellow row becomes (:func:`hvfhv_table`), with the day's own random stream:

* ``request_datetime``: the yellow pickup time;
* ``on_scene_datetime``: the request plus the **wait to pickup**, whole seconds of a lognormal whose
  median depends on the pickup zone (:func:`wait_medians`: :data:`WAIT_MEDIAN_S` at a zone of the
  reference demand, shorter where more trips start, within :data:`WAIT_MEDIAN_RANGE_S`) and whose
  log has the standard deviation :data:`WAIT_SIGMA`; at least one second, so every wait is positive;
* ``pickup_datetime``: on-scene plus a boarding time, uniform in :data:`BOARDING_S`;
* ``trip_time`` and ``trip_miles``: the yellow model's trip time and street distance (its trip-time
  and distance dirt included, a negative one floored at 0, so those rows fail ``clean.fhvhv``);
  ``dropoff_datetime`` = pickup + trip_time;
* the company by :data:`COMPANY_SHARES`, its base numbers, the fares of :data:`FARE`, and the
  shared-ride, access-a-ride and wheelchair flags at the small rates below. The yellow rows with
  missing values (the ``nulls`` dirt) have no ``on_scene_datetime``, as some real HVFHV rows have none.

The yellow dirt that has no HVFHV rule (fares, surcharges, rate codes, passengers) leaves a clean
HVFHV row; the rows dated outside the month stay so (``in_month``).
"""

from __future__ import annotations

import datetime as dt

import numpy as np

from pipeline.fhvhv import COLUMNS, LAYOUT_24, YES
from pipeline.samplecity.demand import ZoneModel
from pipeline.samplecity.lookup import QUEENS_AIRPORTS
from pipeline.samplecity.trips import AIRPORT_TOLL_SHARE, TOLL, choice

#: The edition's version, in the download manifest beside the yellow generator's: raised whenever the
#: same arguments give another HVFHV file.
VERSION = "1.0"
NO = "N"

#: Wait to pickup (on_scene - request): the median (s) at a zone whose weight (its pickups,
#: :attr:`.demand.ZoneModel.weight`) is the median Manhattan zone's; a zone k times busier waits
#: k ** -WAIT_DEMAND_EXPONENT times as long (more cars nearby), within WAIT_MEDIAN_RANGE_S, and a zone
#: with no weight (the airports, the unknown zones) waits the longest. Synthetic: a few minutes, of the
#: order the ridehailing companies advertise for Manhattan.
WAIT_MEDIAN_S = 240.0
WAIT_DEMAND_EXPONENT = 0.2
WAIT_MEDIAN_RANGE_S = (120.0, 600.0)
#: Standard deviation of the log of the wait (a 90th percentile about 1.9 times the median).
WAIT_SIGMA = 0.5
#: Seconds from the car's arrival to the pickup, uniform integers in [low, high] (synthetic).
BOARDING_S = (15, 120)

#: hvfhs_license_num and its share of the trips: HV0003 Uber, HV0005 Lyft, HV0004 Via, HV0002 Juno.
#: Synthetic shares, of the order of the TLC's published 2019 HVFHV trip counts by company.
COMPANY_SHARES = {"HV0003": 0.70, "HV0005": 0.25, "HV0004": 0.04, "HV0002": 0.01}
#: The dispatching bases of each company (base license numbers of the TLC's format, synthetic
#: assignment); Uber's trips carry their base as originating_base_num too, the others none.
BASES = {"HV0003": ("B02764", "B02682", "B02617", "B02870", "B02875"), "HV0005": ("B02510",),
         "HV0004": ("B02800",), "HV0002": ("B02907",)}
ORIGINATING_BASE_COMPANY = "HV0003"
#: Flags (synthetic small rates): a shared ride requested, and matched among those requested; an
#: access-a-ride trip; a wheelchair-accessible vehicle requested, and matched among those.
SHARED_REQUEST_SHARE = 0.05
SHARED_MATCH_SHARE = 0.6
ACCESS_A_RIDE_SHARE = 0.003
WAV_REQUEST_SHARE = 0.004
WAV_MATCH_SHARE = 0.8
#: The rider's fare before fees (synthetic, of the order of 2019 NYC ridehailing prices): a base, per
#: mile, per minute, a minimum; the Black Car Fund and the sales tax are shares of it (NYS: 2.5% and
#: 8.875%); the congestion surcharge of a trip to, from or in Manhattan ($2.75, $0.75 shared: NYS
#: congestion surcharge on FHV trips from February 2019); tips on a share of the trips.
FARE = {"base": 2.55, "per_mile": 1.75, "per_minute": 0.35, "minimum": 8.0}
BCF_RATE = 0.025
SALES_TAX_RATE = 0.08875
CONGESTION_FHV, CONGESTION_SHARED = 2.75, 0.75
TIP_SHARE, TIP_RATE = 0.15, 0.18
#: The driver's pay as a share of the base fare (synthetic; tips and tolls are not in it).
DRIVER_SHARE = 0.75

#: Which child of a day's SeedSequence the HVFHV fields draw on: after the two that
#: :func:`.month.day_rows` spawns (window, outside), so the requests are the yellow rows unchanged.
DAY_STREAM = 2

TIMESTAMPS = ("request_datetime", "on_scene_datetime", "pickup_datetime", "dropoff_datetime")
FLAGS = ("shared_request_flag", "shared_match_flag", "access_a_ride_flag", "wav_request_flag", "wav_match_flag")
MONEY = ("base_passenger_fare", "tolls", "bcf", "sales_tax", "congestion_surcharge", "airport_fee", "tips",
         "driver_pay")


def trips_schema():
    """The 24-column layout's columns, in the TLC's order, with the types of its parquet files."""
    import pyarrow as pa

    types = {**{c: pa.timestamp("us") for c in TIMESTAMPS}, **{c: pa.float64() for c in MONEY},
             "PULocationID": pa.int64(), "DOLocationID": pa.int64(), "trip_miles": pa.float64(),
             "trip_time": pa.int64()}
    return pa.schema([(c, types.get(c, pa.string())) for c in COLUMNS[LAYOUT_24]])


def wait_medians(zm: ZoneModel) -> np.ndarray:
    """The median wait to pickup (s) per LocationID (265): :data:`WAIT_MEDIAN_S` x (weight / the median
    Manhattan weight) ** -:data:`WAIT_DEMAND_EXPONENT`, within :data:`WAIT_MEDIAN_RANGE_S`."""
    low, high = WAIT_MEDIAN_RANGE_S
    ref = float(np.median(zm.weight[zm.manhattan & (zm.weight > 0)]))
    with np.errstate(divide="ignore"):
        m = WAIT_MEDIAN_S * np.power(np.where(zm.weight > 0, zm.weight / ref, np.inf), -WAIT_DEMAND_EXPONENT)
    return np.clip(np.where(zm.weight > 0, m, high), low, high)


def day_stream(day_seed: np.random.SeedSequence) -> np.random.Generator:
    """The day's HVFHV stream: the child :data:`DAY_STREAM` of its SeedSequence, whatever was spawned before."""
    return np.random.default_rng(np.random.SeedSequence(day_seed.entropy,
                                                        spawn_key=(*day_seed.spawn_key, DAY_STREAM)))


def _flags(rng: np.random.Generator, n: int, share: float, of: np.ndarray | None = None) -> np.ndarray:
    yes = rng.random(n) < share
    return yes & of if of is not None else yes


def _text(yes: np.ndarray):
    import pyarrow as pa

    return pa.array(np.where(yes, YES, NO))


def hvfhv_table(cols: dict[str, np.ndarray], day: dt.date, zm: ZoneModel, medians: np.ndarray,
                rng: np.random.Generator):
    """A day's yellow rows (:func:`.month.day_rows`) as HVFHV records (an Arrow table of :func:`trips_schema`)."""
    import pyarrow as pa

    n = len(cols["pickup_s"])
    pu, do = cols["PULocationID"], cols["DOLocationID"]
    request = (_epoch_s(day) + cols["day_offset"] * 86_400 + cols["pickup_s"]).astype(np.int64)
    wait = np.maximum(1, np.rint(rng.lognormal(np.log(medians[pu - 1]), WAIT_SIGMA))).astype(np.int64)
    boarding = rng.integers(BOARDING_S[0], BOARDING_S[1] + 1, n)
    on_scene = request + wait
    pickup = on_scene + boarding
    trip_time = np.maximum(cols["duration_s"], 0).astype(np.int64)
    miles = np.maximum(cols["trip_distance"], 0.0)

    company_ids = np.array(list(COMPANY_SHARES))
    company = choice(rng, (company_ids, np.array(list(COMPANY_SHARES.values()))), n)
    base = np.empty(n, dtype=object)
    for c, bases in BASES.items():
        rows = company == c
        base[rows] = np.array(bases, dtype=object)[rng.integers(0, len(bases), int(rows.sum()))]
    shared_request = _flags(rng, n, SHARED_REQUEST_SHARE)
    shared_match = _flags(rng, n, SHARED_MATCH_SHARE, shared_request)
    wav_request = _flags(rng, n, WAV_REQUEST_SHARE)
    wav_match = _flags(rng, n, WAV_MATCH_SHARE, wav_request)
    access_a_ride = _flags(rng, n, ACCESS_A_RIDE_SHARE)

    fare = np.round(np.maximum(FARE["minimum"], FARE["base"] + FARE["per_mile"] * miles
                               + FARE["per_minute"] * trip_time / 60), 2)
    airport = np.isin(pu, QUEENS_AIRPORTS) | np.isin(do, QUEENS_AIRPORTS)
    tolls = np.where(airport & (rng.random(n) < AIRPORT_TOLL_SHARE), TOLL, 0.0)
    manhattan = zm.manhattan[pu - 1] | zm.manhattan[do - 1]
    congestion = np.where(manhattan, np.where(shared_match, CONGESTION_SHARED, CONGESTION_FHV), 0.0)
    tips = np.where(rng.random(n) < TIP_SHARE, np.round(TIP_RATE * fare, 2), 0.0)

    def ts(seconds: np.ndarray, mask=None):
        return pa.array((seconds * 1_000_000).view("datetime64[us]"), mask=mask)

    null_on_scene = cols["nulls"] if cols["nulls"].any() else None
    originating = np.where(company == ORIGINATING_BASE_COMPANY, base, None)
    arrays = {
        "hvfhs_license_num": pa.array(company),
        "dispatching_base_num": pa.array(base, pa.string()),
        "originating_base_num": pa.array(originating, pa.string()),
        "request_datetime": ts(request),
        "on_scene_datetime": ts(on_scene, null_on_scene),
        "pickup_datetime": ts(pickup),
        "dropoff_datetime": ts(pickup + trip_time),
        "PULocationID": pa.array(pu.astype(np.int64)),
        "DOLocationID": pa.array(do.astype(np.int64)),
        "trip_miles": pa.array(miles),
        "trip_time": pa.array(trip_time),
        "base_passenger_fare": pa.array(fare),
        "tolls": pa.array(tolls),
        "bcf": pa.array(np.round(BCF_RATE * fare, 2)),
        "sales_tax": pa.array(np.round(SALES_TAX_RATE * fare, 2)),
        "congestion_surcharge": pa.array(congestion),
        "airport_fee": pa.nulls(n, pa.float64()),  # none in the synthetic month
        "tips": pa.array(tips),
        "driver_pay": pa.array(np.round(DRIVER_SHARE * fare, 2)),
        "shared_request_flag": _text(shared_request),
        "shared_match_flag": _text(shared_match),
        "access_a_ride_flag": _text(access_a_ride),
        "wav_request_flag": _text(wav_request),
        "wav_match_flag": _text(wav_match),
    }
    schema = trips_schema()
    return pa.Table.from_arrays([arrays[c] for c in schema.names], schema=schema)


def _epoch_s(day: dt.date) -> int:
    return (day - dt.date(1970, 1, 1)).days * 86_400


def facts(zm: ZoneModel, medians: np.ndarray, top_ids: list[int]) -> dict:
    """What the download manifest records of the edition: its version and its synthetic models."""
    return {
        "edition": "fhvhv", "edition_version": VERSION, "layout": LAYOUT_24,
        "wait_to_pickup": {"distribution": "lognormal", "median_s": WAIT_MEDIAN_S,
                           "demand_exponent": WAIT_DEMAND_EXPONENT, "median_range_s": list(WAIT_MEDIAN_RANGE_S),
                           "sigma": WAIT_SIGMA,
                           "median_s_by_zone": {str(z): round(float(medians[z - 1]), 3) for z in sorted(top_ids)}},
        "boarding_s": list(BOARDING_S),
        "company_shares": dict(COMPANY_SHARES),
    }
