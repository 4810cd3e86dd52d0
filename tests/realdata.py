"""Build TLC-format inputs from the real fixtures in ../shared/data/real (in a temp dir).

The Great Expectations monthly samples carry real 2019 trips with snake_case column
names; :func:`ge_sample_parquet` renames them to the TLC names and writes the
parquet schema of the TLC's published files.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import polars as pl

from tests.helpers import REAL_DIR

GE_TO_TLC = {
    "vendor_id": "VendorID",
    "pickup_datetime": "tpep_pickup_datetime",
    "dropoff_datetime": "tpep_dropoff_datetime",
    "passenger_count": "passenger_count",
    "trip_distance": "trip_distance",
    "rate_code_id": "RatecodeID",
    "store_and_fwd_flag": "store_and_fwd_flag",
    "pickup_location_id": "PULocationID",
    "dropoff_location_id": "DOLocationID",
    "payment_type": "payment_type",
}
SHAPEFILE = REAL_DIR / "taxi_zones" / "taxi_zones.shp"
LOOKUP = REAL_DIR / "taxi+_zone_lookup.csv"


def ge_sample_csv(month: int) -> Path:
    return REAL_DIR / "yellow_tripdata_samples_2019" / f"yellow_tripdata_sample_2019-{month:02d}.csv"


def ge_sample_frame(*months: int) -> pl.DataFrame:
    """The GE samples of ``months`` (2019) with TLC column names and dtypes."""
    frames = []
    for m in months:
        df = pl.read_csv(ge_sample_csv(m), infer_schema_length=None).rename(GE_TO_TLC)
        frames.append(
            df.with_columns(
                pl.col("tpep_pickup_datetime", "tpep_dropoff_datetime").str.to_datetime(time_unit="us"),
                pl.col("VendorID", "PULocationID", "DOLocationID", "payment_type").cast(pl.Int64),
                pl.col("passenger_count", "RatecodeID").cast(pl.Float64),
                pl.col("fare_amount", "extra", "mta_tax", "tip_amount", "tolls_amount",
                       "improvement_surcharge", "total_amount", "congestion_surcharge").cast(pl.Float64),
                pl.lit(None, dtype=pl.Float64).alias("airport_fee"),
            )
        )
    return pl.concat(frames)


def ge_sample_parquet(out: Path, *months: int) -> Path:
    ge_sample_frame(*months).write_parquet(out)
    return out


def shapefile_zip(out: Path) -> Path:
    """Zip the official shapefile's four parts (as TLC distributes it)."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for ext in ("shp", "shx", "dbf", "prj"):
            z.write(SHAPEFILE.with_suffix(f".{ext}"), f"taxi_zones.{ext}")
    return out
