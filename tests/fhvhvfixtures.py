"""Hand-made High Volume FHV inputs for known-answer tests, in both of the TLC's layouts."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import polars as pl

from pipeline.fhvhv import COLUMNS, LAYOUT_7, LAYOUT_24

D = dt.datetime

# A 24-column trip that passes every rule: Monday 2 Dec 2019, requested 08:10, picked up 08:15, Manhattan.
VALID_24 = {
    "hvfhs_license_num": "HV0003", "dispatching_base_num": "B02764", "originating_base_num": "B02764",
    "request_datetime": D(2019, 12, 2, 8, 10), "on_scene_datetime": D(2019, 12, 2, 8, 14),
    "pickup_datetime": D(2019, 12, 2, 8, 15), "dropoff_datetime": D(2019, 12, 2, 8, 27),
    "PULocationID": 236, "DOLocationID": 237, "trip_miles": 1.8, "trip_time": 720, "base_passenger_fare": 12.0,
    "tolls": 0.0, "bcf": 0.3, "sales_tax": 1.1, "congestion_surcharge": 2.75, "airport_fee": 0.0, "tips": 2.0,
    "driver_pay": 9.0, "shared_request_flag": "N", "shared_match_flag": "N", "access_a_ride_flag": "N",
    "wav_request_flag": "N", "wav_match_flag": "N",
}
SCHEMA_24 = {
    **{c: pl.String for c in COLUMNS[LAYOUT_24]},
    **{c: pl.Datetime("ns") for c in ("request_datetime", "on_scene_datetime", "pickup_datetime",
                                       "dropoff_datetime")},
    "PULocationID": pl.Int64, "DOLocationID": pl.Int64, "trip_miles": pl.Float64, "trip_time": pl.Int64,
    **{c: pl.Float64 for c in ("base_passenger_fare", "tolls", "bcf", "sales_tax", "congestion_surcharge",
                               "airport_fee", "tips", "driver_pay")},
}
assert list(VALID_24) == list(COLUMNS[LAYOUT_24])

# The same trip in the 2019 seven-column layout (SR_Flag empty: a ride alone).
VALID_7 = {"hvfhs_license_num": "HV0003", "dispatching_base_num": "B02764", "pickup_datetime": D(2019, 12, 2, 8, 15),
           "dropoff_datetime": D(2019, 12, 2, 8, 27), "PULocationID": 236, "DOLocationID": 237, "SR_Flag": None}
SCHEMA_7 = {"hvfhs_license_num": pl.String, "dispatching_base_num": pl.String, "pickup_datetime": pl.Datetime("us"),
            "dropoff_datetime": pl.Datetime("us"), "PULocationID": pl.Int64, "DOLocationID": pl.Int64,
            "SR_Flag": pl.Int64}


def trip24(**changes) -> dict:
    return {**VALID_24, **changes}


def trip7(**changes) -> dict:
    return {**VALID_7, **changes}


def frame(rows: list[dict], layout: str) -> pl.DataFrame:
    return pl.DataFrame(rows, schema=SCHEMA_24 if layout == LAYOUT_24 else SCHEMA_7)


def write(path: Path, rows: list[dict], layout: str) -> Path:
    """``rows`` as a parquet file, or as the TLC's CSVs are (text, ``YYYY-MM-DD HH:MM:SS``) for a ``.csv`` path."""
    df = frame(rows, layout)
    if Path(path).suffix == ".csv":
        df.with_columns(pl.col(pl.Datetime).dt.strftime("%Y-%m-%d %H:%M:%S")).write_csv(path)
    else:
        df.write_parquet(path)
    return Path(path)
