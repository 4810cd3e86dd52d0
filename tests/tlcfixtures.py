"""Hand-made TLC inputs for known-answer tests: trips, a zone lookup, and a tiny zone map."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import polars as pl

# A trip that passes every cleaning rule: Monday 2 Dec 2019, 08:15, Manhattan to Manhattan.
VALID = {
    "VendorID": 2,
    "tpep_pickup_datetime": dt.datetime(2019, 12, 2, 8, 15, 0),
    "tpep_dropoff_datetime": dt.datetime(2019, 12, 2, 8, 27, 0),
    "passenger_count": 1.0,
    "trip_distance": 1.8,
    "RatecodeID": 1.0,
    "store_and_fwd_flag": "N",
    "PULocationID": 236,
    "DOLocationID": 237,
    "payment_type": 1,
    "fare_amount": 9.5,
    "extra": 0.0,
    "mta_tax": 0.5,
    "tip_amount": 2.0,
    "tolls_amount": 0.0,
    "improvement_surcharge": 0.3,
    "total_amount": 14.8,
    "congestion_surcharge": 2.5,
    "airport_fee": None,
}

SCHEMA = {
    "VendorID": pl.Int64, "tpep_pickup_datetime": pl.Datetime("us"), "tpep_dropoff_datetime": pl.Datetime("us"),
    "passenger_count": pl.Float64, "trip_distance": pl.Float64, "RatecodeID": pl.Float64,
    "store_and_fwd_flag": pl.String, "PULocationID": pl.Int64, "DOLocationID": pl.Int64, "payment_type": pl.Int64,
    "fare_amount": pl.Float64, "extra": pl.Float64, "mta_tax": pl.Float64, "tip_amount": pl.Float64,
    "tolls_amount": pl.Float64, "improvement_surcharge": pl.Float64, "total_amount": pl.Float64,
    "congestion_surcharge": pl.Float64, "airport_fee": pl.Float64,
}

MANHATTAN = [4, 48, 68, 100, 107, 140, 141, 142, 143, 161, 162, 170, 186, 229, 234, 236, 237, 238, 239, 262, 263]


def trip(**changes) -> dict:
    row = dict(VALID)
    row.update(changes)
    return row


def trips_frame(rows: list[dict]) -> pl.DataFrame:
    return pl.DataFrame(rows, schema=SCHEMA)


def write_trips(path: Path, rows: list[dict]) -> Path:
    trips_frame(rows).write_parquet(path)
    return path


def write_lookup(path: Path, manhattan=MANHATTAN, others=(1, 132, 138, 264, 265)) -> Path:
    lines = ['"LocationID","Borough","Zone","service_zone"']
    for i in manhattan:
        lines.append(f'{i},"Manhattan","Zone {i}","Yellow Zone"')
    for i in others:
        borough = {1: "EWR", 132: "Queens", 138: "Queens"}.get(i, "Unknown")
        lines.append(f'{i},"{borough}","Zone {i}","Boro Zone"')
    path.write_text("\r\n".join(lines) + "\r\n")
    return path
