"""Measure the hour-of-day profile of weekday pickups per Manhattan zone on real 2019 TLC samples.

The paper calibrates the sample city only for the weekday 8-9 AM window; the rest of its day
(category C, :mod:`.funnel`) follows the profile this script measures on the real 2019 samples of
``../shared/data/real`` (``PROVENANCE.md`` there): the Great Expectations 10,000-trip samples of
the TLC's monthly yellow files (January to November 2019, snake_case column names) and the
classic TLC zone lookup. It writes ``pipeline/samplecity/hourly_profile.csv``, which is committed,
so a clone without ``../shared`` generates the same sample city; this script is how it was made::

    python -m pipeline.samplecity.measure_profile --real ../shared/data/real \\
        --out pipeline/samplecity/hourly_profile.csv

The rule: trips on Monday to Friday of 2019, US federal holidays excluded, with pickup and
dropoff in Manhattan (the lookup's ``Borough``). Per pickup zone, the share of its trips in each
hour of the day 0..23. A zone with fewer than :data:`MIN_TRIPS` trips takes the profile of its
group, the lookup's ``service_zone`` (:data:`GROUP_COLUMN`); a group with fewer takes the
profile of all of Manhattan. Nothing of the real files is copied: only the 69 x 24 shares.
"""

from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path

import polars as pl

#: The samples and the lookup, relative to the real-data folder (``PROVENANCE.md`` there).
SAMPLES_GLOB = "yellow_tripdata_samples_2019/yellow_tripdata_sample_2019-*.csv"
LOOKUP = "taxi+_zone_lookup.csv"
#: The samples' (Great Expectations) names of the columns used, and the TLC names they stand for.
GE_COLUMNS = {"pickup_datetime": "tpep_pickup_datetime", "pickup_location_id": "PULocationID",
              "dropoff_location_id": "DOLocationID"}
TIMESTAMP_FORMAT = "%Y-%m-%d %H:%M:%S"  # the samples' timestamps (PROVENANCE.md)
YEAR = 2019
BOROUGH = "Manhattan"
#: US federal holidays of 2019 on a weekday (OPM's 2019 calendar): offices close, so their
#: mornings are not a working day's. Veterans Day and Columbus Day included, as federal.
FEDERAL_HOLIDAYS = tuple(dt.date(YEAR, m, d) for m, d in (
    (1, 1), (1, 21), (2, 18), (5, 27), (7, 4), (9, 2), (10, 14), (11, 11), (11, 28)))
#: Fewest trips for a zone's own profile (and a group's). The hour-8 share scales the zone's
#: whole day in the sample city (day = morning hour x share[h] / share[8]), so it must rest on
#: enough 8-9 AM trips for its relative standard error to stay moderate; docs/data.md has what
#: this floor gives on the real samples.
MIN_TRIPS = 500
#: The zone groups: the lookup's service_zone, which splits Manhattan into the yellow-cab zone
#: (55 zones, Midtown and downtown to about 96th/110th Street) and the "Boro Zone" of Upper
#: Manhattan and Roosevelt Island (14), the northern, residential part, whose day differs.
GROUP_COLUMN = "service_zone"
HOURS = 24
SHARE_COLUMNS = [f"share_h{h:02d}" for h in range(HOURS)]
SOURCES = ("zone", "group", "borough")  # where a row's shares come from


def manhattan_zones(lookup: Path) -> pl.DataFrame:
    """LocationID and group of every zone of the borough in the lookup."""
    return (pl.scan_csv(lookup)
            .filter(pl.col("Borough") == BOROUGH)
            .select(pl.col("LocationID").cast(pl.Int64), pl.col(GROUP_COLUMN).alias("group"))
            .sort("LocationID")
            .collect())


def sample_files(real: Path) -> list[Path]:
    files = sorted(real.glob(SAMPLES_GLOB))
    if not files:
        raise FileNotFoundError(f"{real / SAMPLES_GLOB}: no real 2019 samples")
    return files


def weekday_trips(files: list[Path], zones: list[int]) -> pl.LazyFrame:
    """Pickup zone and hour of the weekday trips within the borough (module docstring)."""
    pickup = pl.col("tpep_pickup_datetime")
    return (pl.scan_csv(files, infer_schema_length=None)
            .select(list(GE_COLUMNS)).rename(GE_COLUMNS)
            .with_columns(pickup.str.to_datetime(TIMESTAMP_FORMAT))
            .filter(pl.col("PULocationID").is_in(zones) & pl.col("DOLocationID").is_in(zones)
                    & (pickup.dt.year() == YEAR) & (pickup.dt.weekday() <= 5)  # polars: Monday = 1
                    & ~pickup.dt.date().is_in(FEDERAL_HOLIDAYS))
            .select(pl.col("PULocationID").cast(pl.Int64).alias("LocationID"),
                    pickup.dt.hour().cast(pl.Int64).alias("hour")))


def hour_counts(trips: pl.LazyFrame, zones: pl.DataFrame) -> pl.DataFrame:
    """Trips per zone (every zone of ``zones``, none missing) and hour: LocationID, group, hour, n."""
    grid = zones.join(pl.DataFrame({"hour": range(HOURS)}, schema={"hour": pl.Int64}), how="cross")
    n = trips.group_by("LocationID", "hour").agg(pl.len().cast(pl.Int64).alias("n")).collect()
    return grid.join(n, on=["LocationID", "hour"], how="left").with_columns(pl.col("n").fill_null(0))


def _shares(counts: pl.DataFrame, key: list[str]) -> pl.DataFrame:
    """Per ``key``: its trips and its share of them in each hour (columns of :data:`SHARE_COLUMNS`;
    NaN for a key without trips)."""
    total = pl.col("n").sum().over(key)
    per_hour = (counts.group_by(*key, "hour").agg(pl.col("n").sum())
                .with_columns(total.alias("trips"), (pl.col("n") / total).alias("share")))
    wide = per_hour.sort("hour").pivot(on="hour", index=[*key, "trips"], values="share").sort(key)
    return wide.rename({str(h): c for h, c in enumerate(SHARE_COLUMNS)}).select(*key, "trips", *SHARE_COLUMNS)


def _usable(row: dict, min_trips: int) -> bool:
    """Enough trips for a profile of its own, some of them at 8-9 AM (whose share scales the day)."""
    return row["trips"] >= min_trips and row["share_h08"] > 0


def profiles(counts: pl.DataFrame, min_trips: int = MIN_TRIPS) -> pl.DataFrame:
    """One row per zone: LocationID, source, trips (the zone's own), the shares of its source."""
    borough = counts.with_columns(pl.lit(BOROUGH).alias("borough"))
    everywhere = _shares(borough, ["borough"]).row(0, named=True)
    if not _usable(everywhere, min_trips):
        raise ValueError(f"{BOROUGH}: {everywhere['trips']} trips, fewer than the minimum {min_trips}")
    groups = {r["group"]: r for r in _shares(counts, ["group"]).iter_rows(named=True)
              if _usable(r, min_trips)}
    rows = []
    for r in _shares(counts, ["LocationID", "group"]).iter_rows(named=True):
        if _usable(r, min_trips):
            source, shares = "zone", r
        elif r["group"] in groups:
            source, shares = "group", groups[r["group"]]
        else:
            source, shares = "borough", everywhere
        rows.append({"LocationID": r["LocationID"], "source": source, "trips": r["trips"],
                     **{c: shares[c] for c in SHARE_COLUMNS}})
    return pl.DataFrame(rows, schema={"LocationID": pl.Int64, "source": pl.String, "trips": pl.Int64,
                                      **{c: pl.Float64 for c in SHARE_COLUMNS}})


def header(files: list[Path], counts: pl.DataFrame, table: pl.DataFrame, min_trips: int) -> list[str]:
    """The CSV's comment lines: what was measured on which files, and the rule."""
    by_source = dict(table.group_by("source").len().iter_rows())
    return [
        "Hour-of-day profile of weekday pickups per Manhattan zone, the sample city's day outside 8-9 AM.",
        "Made by: python -m pipeline.samplecity.measure_profile --real ../shared/data/real "
        "--out pipeline/samplecity/hourly_profile.csv",
        f"Measured on the real TLC yellow-trip samples of ../shared/data/real ({LOOKUP} for the boroughs): "
        + ", ".join(f.name for f in files),
        f"Trips: Monday to Friday of {YEAR} except the federal holidays, pickup and dropoff in {BOROUGH}: "
        f"{int(counts['n'].sum())} trips.",
        f"share_hHH: share of the profile's trips picked up in hour HH; trips: the zone's own trips. source: "
        f"zone (its own, at least {min_trips} trips and some at 8-9 AM), group (its {GROUP_COLUMN}, "
        f"at least {min_trips} trips), borough (all of {BOROUGH}).",
        "Rows by source: " + ", ".join(f"{s} {by_source.get(s, 0)}" for s in SOURCES) + ".",
    ]


def write_profile(path: Path, table: pl.DataFrame, comments: list[str]) -> None:
    """The table as CSV under ``#`` comment lines; shares as Python's shortest round-trip floats."""
    lines = [f"# {c}" for c in comments] + [",".join(table.columns)]
    for r in table.iter_rows():
        lines.append(",".join([str(r[0]), r[1], str(r[2]), *(repr(float(x)) for x in r[3:])]))
    path.write_text("\n".join(lines) + "\n")


def measure(real: Path, min_trips: int = MIN_TRIPS) -> tuple[pl.DataFrame, list[str]]:
    """The profile table of the real samples in ``real`` and its comment lines."""
    zones = manhattan_zones(real / LOOKUP)
    files = sample_files(real)
    counts = hour_counts(weekday_trips(files, zones["LocationID"].to_list()), zones)
    table = profiles(counts, min_trips)
    return table, header(files, counts, table, min_trips)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", type=Path, required=True, help="the real-data folder (../shared/data/real)")
    ap.add_argument("--out", type=Path, required=True, help="the CSV to write")
    args = ap.parse_args(argv)
    table, comments = measure(args.real)
    write_profile(args.out, table, comments)
    print(f"{args.out}: {table.height} zones; " + comments[-1])


if __name__ == "__main__":
    main()
