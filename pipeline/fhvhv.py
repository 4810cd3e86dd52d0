"""Reading the TLC's High Volume For-Hire Vehicle trip records (Uber, Lyft, Via, Juno), in either layout.

The TLC published these months from February 2019 in a seven-column layout, then republished them
with 24 columns (the request and on-scene times, miles, trip time, fares and the shared-ride and
access-a-ride flags). :func:`scan_fhvhv` recognises the layout by the file's header (names matched
without case, extra columns allowed: the TLC adds fees over the years) and returns a lazy frame of
the canonical columns below, so that the cleaning rules are written once per layout; anything else
is a :class:`~common.errors.UserError` naming the file and the columns each layout expects.

A parquet file is read as the yellow reader reads one (:func:`pipeline.tlc.check_parquet`); a file
named ``*.csv`` as CSV, every value text first and then cast (a value that is no number or time
becomes null and fails the rule that tests it), as the TLC's 2019 CSVs come.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import polars as pl

from common.errors import UserError
from pipeline.tlc import as_dtype, check_parquet

# The two layouts, in the TLC's column order (TLC, Data Dictionary - High Volume FHV Trip Records).
LAYOUT_7 = "7-column"
LAYOUT_24 = "24-column"
COLUMNS = {
    LAYOUT_7: ("hvfhs_license_num", "dispatching_base_num", "pickup_datetime", "dropoff_datetime", "PULocationID",
               "DOLocationID", "SR_Flag"),
    LAYOUT_24: ("hvfhs_license_num", "dispatching_base_num", "originating_base_num", "request_datetime",
                "on_scene_datetime", "pickup_datetime", "dropoff_datetime", "PULocationID", "DOLocationID",
                "trip_miles", "trip_time", "base_passenger_fare", "tolls", "bcf", "sales_tax", "congestion_surcharge",
                "airport_fee", "tips", "driver_pay", "shared_request_flag", "shared_match_flag", "access_a_ride_flag",
                "wav_request_flag", "wav_match_flag"),
}
LAYOUT_NAMES = {LAYOUT_7: "the 2019 seven-column layout", LAYOUT_24: "the republished 24-column layout"}

# Canonical name -> (the file's column, dtype), per layout: what the cleaning rules read.
_BOTH = {
    "company": ("hvfhs_license_num", pl.String()),
    "pickup": ("pickup_datetime", pl.Datetime("us")),
    "dropoff": ("dropoff_datetime", pl.Datetime("us")),
    "PULocationID": ("PULocationID", pl.Int64()),
    "DOLocationID": ("DOLocationID", pl.Int64()),
}
CANONICAL = {
    LAYOUT_7: {**_BOTH, "sr_flag": ("SR_Flag", pl.Int64())},
    LAYOUT_24: {**_BOTH, "request": ("request_datetime", pl.Datetime("us")),
                "on_scene": ("on_scene_datetime", pl.Datetime("us")), "trip_miles": ("trip_miles", pl.Float64()),
                "trip_time": ("trip_time", pl.Int64()), "shared_match_flag": ("shared_match_flag", pl.String()),
                "access_a_ride_flag": ("access_a_ride_flag", pl.String())},
}
YES = "Y"  # the 24-column layout's flags are Y or N
SR_SHARED = 1  # SR_Flag: 1 for a trip of a shared-ride chain, empty otherwise (the 2019 data dictionary)


@dataclass(frozen=True)
class FhvhvFile:
    """One HVFHV file: its layout and the lazy frame of its canonical columns."""

    layout: str
    frame: pl.LazyFrame


def layout_of(names: list[str], label: str) -> str:
    """The layout whose every column the header ``names`` holds (24-column first), or a one-line UserError."""
    have = {n.lower() for n in names}
    missing = {k: [c for c in cols if c.lower() not in have] for k, cols in COLUMNS.items()}
    for layout in (LAYOUT_24, LAYOUT_7):
        if not missing[layout]:
            return layout
    closest = min(missing, key=lambda k: len(missing[k]))
    hint = ("; it is a yellow-taxi file: set data.service: yellow" if "tpep_pickup_datetime" in have else "")
    raise UserError(
        f"{label}: not a High Volume FHV trips file (data.service: fhvhv): expected the columns of "
        f"{LAYOUT_NAMES[LAYOUT_7]} ({', '.join(COLUMNS[LAYOUT_7])}) or of {LAYOUT_NAMES[LAYOUT_24]}; "
        f"missing {', '.join(missing[closest])} of {LAYOUT_NAMES[closest]} (found: {', '.join(names)}){hint}")


def _is_csv(path: Path) -> bool:
    return path.suffix.lower() == ".csv"


def _scan(path: Path, label: str) -> tuple[pl.LazyFrame, dict[str, pl.DataType]]:
    """The file's lazy frame and its schema (a CSV all text)."""
    if _is_csv(path):
        if not path.is_file():
            raise UserError(f"{label}: trips file not found")
        lf = pl.scan_csv(path, infer_schema=False)
    else:
        check_parquet(path, label=label).close()
        lf = pl.scan_parquet(path)
    try:
        return lf, dict(lf.collect_schema())
    except pl.exceptions.PolarsError as exc:
        raise UserError(f"{label}: could not be read: {exc}") from None


def header(path: str | Path, label: str | None = None) -> str:
    """The layout of the file at ``path`` from its header alone (the download stage's check)."""
    path = Path(path)
    label = label or str(path)
    _, schema = _scan(path, label)
    return layout_of(list(schema), label)


def scan_fhvhv(path: str | Path, label: str | None = None) -> FhvhvFile:
    """Lazy frame of an HVFHV trips file (parquet, or CSV) with the canonical columns of its layout."""
    path = Path(path)
    label = label or str(path)
    lf, schema = _scan(path, label)
    names = list(schema)
    layout = layout_of(names, label)
    used = {col.lower() for col, _ in CANONICAL[layout].values()}
    by_lower = {}
    for n in names:
        if n.lower() in by_lower and n.lower() in used:
            raise UserError(f"{label}: columns {by_lower[n.lower()]} and {n} differ only in case; column names are "
                            "matched without case, so expected only one of them (drop or rename the other)")
        by_lower[n.lower()] = n
    exprs = []
    for canon, (col, want) in CANONICAL[layout].items():
        actual = by_lower[col.lower()]
        exprs.append(as_dtype(actual, schema[actual], want, label).alias(canon))
    return FhvhvFile(layout, lf.select(exprs))
