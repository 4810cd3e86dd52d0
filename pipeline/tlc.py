"""Reading TLC files: the trip schema across vintages, and the zone lookup.

TLC has re-published its yellow-trip files several times and the schema drifted:
column-name case (``airport_fee`` / ``Airport_fee``, ``VendorID`` / ``vendorid``),
integer or double ``passenger_count`` and ``RatecodeID``, nanosecond or
microsecond timestamps, occasionally time-zone-aware timestamps. :func:`scan_trips`
hides that: it returns a lazy frame with the canonical names and dtypes below, so
the cleaning rules are written once.

The stages read copies in ``data/raw``; :class:`RawLabel` names such a copy in
messages together with the user's file (``data.local.*`` or ``data.urls.*``)
it came from, as the download manifest records.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from common import paths
from common.errors import UserError
from pipeline.schema import month_label

# Canonical name -> dtype of every column the pipeline uses.
TRIP_COLUMNS: dict[str, pl.DataType] = {
    "tpep_pickup_datetime": pl.Datetime("us"),
    "tpep_dropoff_datetime": pl.Datetime("us"),
    "passenger_count": pl.Float64(),
    "trip_distance": pl.Float64(),
    "RatecodeID": pl.Float64(),
    "PULocationID": pl.Int64(),
    "DOLocationID": pl.Int64(),
    "fare_amount": pl.Float64(),
    "mta_tax": pl.Float64(),
    "improvement_surcharge": pl.Float64(),
    "total_amount": pl.Float64(),
    "congestion_surcharge": pl.Float64(),
}

LOOKUP_COLUMNS = ("LocationID", "Borough", "Zone", "service_zone")
NYC_TZ = "America/New_York"


def check_parquet(path: Path, what: str = "trips file", label: str | None = None) -> pq.ParquetFile:
    """Open ``path`` as parquet or raise a UserError saying what is wrong.

    Messages start with ``label`` (default: the path), so callers can name the
    parameter or URL the file came from.
    """
    path = Path(path)
    label = label or str(path)
    if not path.is_file():
        raise UserError(f"{label}: {what} not found")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(4)
        f.seek(max(size - 4, 0))
        tail = f.read(4)
    if size < 12 or head != b"PAR1":
        with open(path, "rb") as f:
            start = f.read(40)
        raise UserError(f"{label}: expected a parquet {what}, but it starts with {start!r}")
    if tail != b"PAR1":
        raise UserError(f"{label}: parquet {what} is truncated ({size} bytes, no PAR1 footer)")
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as exc:  # a damaged footer or metadata
        raise UserError(f"{label}: {what} cannot be read as parquet: {exc}") from None


def _check_unique_names(names: list[str], label: str) -> None:
    """No column may appear twice, and no column the pipeline uses may appear twice up to case.

    An exact duplicate makes the file unreadable for polars. Names are matched
    without case (TLC's spelling drifted across vintages), so ``RatecodeID``
    beside ``ratecodeid`` leaves no way to tell which one holds the data;
    unused columns (``airport_fee`` / ``Airport_fee``) may differ by case.
    """
    exact = [name for name, n in Counter(names).items() if n > 1]
    if exact:
        raise UserError(f"{label}: column {exact[0]} appears {names.count(exact[0])} times; "
                        "expected each column once")
    used = {canon.lower() for canon in TRIP_COLUMNS}
    by_lower: dict[str, list[str]] = {}
    for name in names:
        by_lower.setdefault(name.lower(), []).append(name)
    for spellings in by_lower.values():
        if len(spellings) > 1 and spellings[0].lower() in used:
            raise UserError(
                f"{label}: columns {' and '.join(spellings)} differ only in case; column names are matched "
                "without case, so expected only one of them (drop or rename the other)"
            )


def _column_map(names: list[str], label: str) -> dict[str, str]:
    """Map each canonical column to the file's spelling of it (case-insensitive)."""
    _check_unique_names(names, label)
    by_lower = {name.lower(): name for name in names}
    found, missing = {}, []
    for canon in TRIP_COLUMNS:
        actual = by_lower.get(canon.lower())
        if actual is None:
            missing.append(canon)
        else:
            found[canon] = actual
    if missing:
        hint = ("; it is a High Volume FHV file: set data.service: fhvhv" if "hvfhs_license_num" in by_lower
                else "")
        raise UserError(
            f"{label}: missing required column(s) {', '.join(missing)}; "
            f"expected the TLC yellow-trip schema (found: {', '.join(names)}){hint}"
        )
    return found


def _as_datetime(col: str, dtype: pl.DataType, label: str) -> pl.Expr:
    expr = pl.col(col)
    if isinstance(dtype, pl.Datetime):
        if dtype.time_zone is not None:
            # TLC times are local wall-clock times; keep them that way.
            expr = expr.dt.convert_time_zone(NYC_TZ).dt.replace_time_zone(None)
        return expr.dt.cast_time_unit("us")
    if dtype == pl.String:
        return expr.str.to_datetime(time_unit="us", strict=False)
    raise UserError(f"{label}: column {col} has type {dtype}, expected a timestamp")


def scan_trips(path: str | Path, label: str | None = None) -> pl.LazyFrame:
    """Lazy frame of a TLC trips parquet with canonical names and dtypes.

    Messages start with ``label`` (default: the path).
    """
    path = Path(path)
    label = label or str(path)
    parquet = check_parquet(path, label=label)
    names = parquet.schema_arrow.names
    parquet.close()
    cols = _column_map(names, label)
    schema = pl.read_parquet_schema(path)
    exprs = [as_dtype(cols[canon], schema[cols[canon]], want, label).alias(canon)
             for canon, want in TRIP_COLUMNS.items()]
    return pl.scan_parquet(path).select(exprs)


def as_dtype(col: str, have: pl.DataType, want: pl.DataType, label: str) -> pl.Expr:
    """Column ``col`` of the file's dtype ``have`` as ``want`` (a timestamp, a number or text); text that is
    no number becomes null, which fails the rule that tests it."""
    if have == want:
        # Untouched columns let polars push filters into the parquet reader.
        return pl.col(col)
    if isinstance(want, pl.Datetime):
        return _as_datetime(col, have, label)
    if want == pl.String:
        if have in (pl.String, pl.Categorical, pl.Null) or isinstance(have, pl.Enum):
            return pl.col(col).cast(pl.String).str.strip_chars()
        raise UserError(f"{label}: column {col} has type {have}, expected text")
    if have.is_numeric() or have == pl.Null:
        return pl.col(col).cast(want)
    if have == pl.String:
        return pl.col(col).str.strip_chars().cast(want, strict=False)
    raise UserError(f"{label}: column {col} has type {have}, expected a number")


def read_lookup(path: str | Path, label: str | None = None) -> pl.DataFrame:
    """The taxi-zone lookup with columns LocationID (int), Borough, Zone, service_zone.

    Messages start with ``label`` (default: the path).
    """
    path = Path(path)
    label = label or str(path)
    if not path.is_file():
        raise UserError(f"{label}: zone lookup not found")
    try:
        df = pl.read_csv(path, infer_schema=False, encoding="utf8-lossy")
    except (pl.exceptions.PolarsError, OSError) as exc:
        raise UserError(f"{label}: zone lookup is not a readable CSV: {exc}") from None
    rename = {c: canon for c in df.columns for canon in LOOKUP_COLUMNS if c.strip().lower() == canon.lower()}
    df = df.rename(rename)
    missing = [c for c in LOOKUP_COLUMNS if c not in df.columns]
    if missing:
        raise UserError(
            f"{label}: zone lookup lacks column(s) {', '.join(missing)}; expected {', '.join(LOOKUP_COLUMNS)}"
            f" (header: {','.join(df.columns)[:80]!r})"
        )
    if df.is_empty():
        raise UserError(f"{label}: zone lookup has a header but no rows")
    ids = df["LocationID"].str.strip_chars().cast(pl.Int64, strict=False)
    if ids.null_count():
        bad = df.filter(ids.is_null())["LocationID"].head(3).to_list()
        raise UserError(f"{label}: column LocationID has non-integer values, e.g. {bad}")
    return df.select(
        ids.alias("LocationID"),
        *(pl.col(c).str.strip_chars() for c in LOOKUP_COLUMNS[1:]),
    )


def borough_ids(lookup: pl.DataFrame, borough: str, label: object) -> list[int]:
    """LocationIDs of ``borough`` (case-insensitive), or a UserError naming the lookup's ``label`` if none."""
    ids = lookup.filter(pl.col("Borough").str.to_lowercase() == borough.lower())["LocationID"]
    if ids.is_empty():
        known = sorted(set(lookup["Borough"].drop_nulls().to_list()))
        raise UserError(f"{label}: no zones in borough '{borough}' (param 'borough'); boroughs present: {known}")
    return sorted(ids.unique().to_list())


# ---------------------------------------------------------- where data/raw came from
#: data/raw file name -> its key under ``data.local`` and ``data.urls`` (the names pipeline.download writes).
SOURCE_KEYS = {paths.RAW_TRIPS.name: "trips", paths.RAW_ZONES.name: "zones", paths.RAW_LOOKUP.name: "lookup"}


def trips_names(months: list[tuple[int, int]]) -> list[str]:
    """The trips files of ``months`` in data/raw, relative to it, in the order of ``months``.

    One month is the file ``trips.parquet``. Several are one file per month in the
    directory ``trips.parquet/`` (``trips.parquet/2019-10.parquet``, ...), so that the ``clean``
    stage's DVC dependency ``data/raw/trips.parquet`` is exactly the trips whatever the months.
    """
    if len(months) == 1:
        return [paths.RAW_TRIPS.name]
    return [f"{paths.RAW_TRIPS.name}/{month_label(y, m)}.parquet" for y, m in months]


def manifest_service(manifest: dict) -> str:
    """The service whose trips data/raw holds: the manifest's ``service``, absent for yellow (the default run's
    manifest is the one it always was)."""
    return manifest.get("service", "yellow")


def manifest_months(manifest: dict) -> list[tuple[int, int]]:
    """The months the download manifest says data/raw holds: its ``months``, or its one ``year``/``month``."""
    if manifest.get("months"):
        return [(int(m[:4]), int(m[5:7])) for m in manifest["months"]]
    return [(int(manifest["year"]), int(manifest["month"]))]


def _raw_name(raw_path: Path) -> str:
    """A data/raw file's name as the manifest lists it (``trips.parquet/2019-10.parquet`` for a month's file)."""
    if raw_path.parent.name == paths.RAW_TRIPS.name:
        return f"{raw_path.parent.name}/{raw_path.name}"
    return raw_path.name


def _manifest_entry(manifest: object, name: str) -> dict | None:
    """The manifest's entry for file ``name``; None if the manifest is not the expected shape."""
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, list):
        return None
    return next((f for f in files if isinstance(f, dict) and f.get("name") == name), None)


def origin_label(raw_path: str | Path, manifest: object) -> str:
    """``raw_path`` named with the user's file it came from, as the download manifest records it.

    E.g. ``data.local.zones (/home/me/zones.zip, copied to data/raw/taxi_zones.zip)``: an error
    found in the copy is fixed in the user's file. The bare path where the manifest does not say
    (the sample city's files, no manifest, an unexpected one).
    """
    raw_path = Path(raw_path)
    name = _raw_name(raw_path)
    key = SOURCE_KEYS.get(name.split("/")[0])
    entry = _manifest_entry(manifest, name)
    if key is None or entry is None:
        return str(raw_path)
    if "url" in entry:
        if key == "trips" and manifest_service(manifest) == "fhvhv":
            key = "fhvhv_trips"
        return f"data.urls.{key} ({entry['url']}, downloaded to {raw_path})"
    if "path" in entry:
        how = "zipped into" if "members" in entry else "copied to"  # download zips a local .shp
        return f"data.local.{key} ({entry['path']}, {how} {raw_path})"
    return str(raw_path)


class RawLabel:
    """:func:`origin_label` of a data/raw file, reading the manifest only when put in a message.

    A stage whose outputs do not depend on the manifest (zones) does not list it among its DVC
    deps, so it must not read it on a run that succeeds; formatting this label happens only on
    the way to an error.
    """

    def __init__(self, raw_path: str | Path, manifest_path: str | Path = paths.RAW_MANIFEST):
        self.raw_path, self.manifest_path = Path(raw_path), Path(manifest_path)

    def __str__(self) -> str:
        try:
            manifest = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError):  # a label must not raise an error of its own: keep the bare path
            manifest = None
        return origin_label(self.raw_path, manifest)
