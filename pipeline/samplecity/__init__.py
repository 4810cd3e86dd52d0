"""The sample city: an offline, seeded, TLC-format December 2019 built from the paper's figures.

:func:`generate` writes three files that later stages cannot tell from the real TLC downloads:

* ``trips.parquet``: a month of yellow-taxi trips in the TLC 2019 schema;
* ``taxi_zones.zip``: a zone shapefile in EPSG:2263 with the TLC attribute columns;
* ``taxi_zone_lookup.csv``: the TLC lookup (quoted, CRLF, 265 rows).

Its inputs are the paper's published figures (``paper``, described in
``paper/README.md``): its tables, and its own origin-destination demand as the
authors published it. The paper gives the sample city only its 8-9 AM calibration; its
other weekday hours follow an hour-of-day profile measured on real 2019 TLC samples
(``hourly_profile.csv``, 69 zones x 24 shares, committed; :mod:`.measure_profile` made it).
Nothing else of the real TLC files (names, shapes or rows) is used. It is calibrated so that
the pipeline recovers the paper's facts:

* the cleaning funnel of the appendix (6,896,317 -> 294,597 -> 255,183 -> 237,727 -> 200,761),
  exactly, by building the month from row categories of exact sizes (:mod:`.funnel`);
* the per-zone 8-9 AM weekday pickups of 1-21 December (the paper's demand table), exactly,
  so the top 20 zones are the 20 zones of the paper's distance table;
* the published counts: the clean weekday 8-9 AM trips of 1-21 December of every pair of the
  paper's 63 zones that the authors publish (1,585 pairs, the diagonal included) number exactly
  N_ij = 54,000 s / the published mean interarrival time, and every unpublished pair of the 63
  has at most 14 (:mod:`.demand`), none between two of the paper's 20 zones. Among the 20 the
  pipeline's lambda_ij is then the authors' N_ij / 54,000 s: 46,682.7 expected passenger
  arrivals per 10 hours (the paper's test episode has 46,377);
* zone centroids of those 20 zones at the positions recovered from the paper's (lat/lon-swapped)
  distance table (:mod:`pipeline.geo`), so the swapped computation on the sample city's
  centroids reproduces that table (:mod:`.geometry`);
* the dirt of real TLC files, at rates that give the paper's 93% cleaning pass rate.

How the month is built (all counts at the default 6,896,317 rows):

* C, 6,601,720 rows with pickups outside 08:00-09:00, spread over the 31 days (plus a few dated
  2019-11-30, 2020-01-01, 2008-12-31 and 2009-01-01). On a weekday a Manhattan zone's hours
  follow the hour-of-day profile measured on the real 2019 samples (:mod:`.profile`): its own,
  for the zones with at least 500 weekday trips there, else that of its service zone (Yellow
  Zone, Boro Zone). Its day is its calibrated morning times share[h] / share[8], every hour of
  every zone then rescaled by one factor to the day's exact size of C (docs/data.md gives it).
  The rows from the other boroughs, and weekends and Christmas everywhere, keep a synthetic
  daily profile; all of C keeps the gravity model of destinations (below);
* B, 39,414 window rows with a pickup or dropoff outside Manhattan (airports, the other
  boroughs, zones 264/265);
* A2, 17,456 window rows inside Manhattan spoilt by exactly one kind of dirt, of the kinds and
  shares of :data:`.funnel.DIRT_MIX` (congestion surcharge 0, passenger count 0, trip time, rate
  code, distance, MTA tax, fare/total, the null group, improvement surcharge, dates outside the
  month); C and B rows carry the same kinds of dirt at :data:`.funnel.BACKGROUND_DIRT_RATE`;
* A1, 237,727 clean rows: the paper's per-zone weekday table over the 15 weekdays of 1-21
  December (plus small counts for the component's six zones missing from it), with the
  published counts per pair and the rest of each zone's pickups on unpublished pairs and
  the Manhattan zones outside the 63 (:mod:`.demand`); 14,080 rows on the weekend days of
  1-21 December and 36,966 on 22-31 December, whose dropoffs (and those of the A2 rows) follow
  the same morning pattern in proportion. Trips outside the window (C) and from the other
  boroughs keep a gravity model of destinations.

Any other month (``data.months``, from 2009-02 on) is built the same way on its own calendar
(:mod:`.dates`): the same categories, the table's weekday rows over the weekdays of its days
1-21 (always 15) and the weekend rows over its weekends of those days; its days 22 to the end
carry clean rows at the first three weeks' weekday and weekend rates instead of December's
quieter holidays, so several months make one stationary demand (docs/data.md has October
2019's counts). Its random streams are its own (``SeedSequence([seed, year, month])``), so a
month's file does not depend on the other months; December 2019 uses the master seed's streams,
so it is the same file alone or among others. :func:`generate_months` writes several months
into one directory.

With fewer rows (``data.sample_rows``, per month) C shrinks first; below the window's 294,597 rows every
category shrinks in proportion (:func:`.funnel.category_sizes`), and each zone's trips per pair
with it (so the published counts are exact only down to 294,597 rows). Rows are written day by
day, in pickup order within a day, in row groups of about a million rows.

Everything random comes from ``numpy.random.SeedSequence(seed)``, one spawned stream per
component (:data:`STREAMS`); the same arguments give byte-identical files. The Manhattan
geometry does not depend on the seed at all.

Modules, in the order :func:`generate` uses them:

* :mod:`.paper`: the paper's tables and published counts, month and calendar, and the facts it states;
* :mod:`.lookup`: LocationIDs, boroughs and service zones; the lookup CSV;
* :mod:`.geometry`: the axis frame and Manhattan's 64 zones with the 20 centroids pinned;
* :mod:`.shapefile`: the isolated zones, the other boroughs, the features and the zip;
* :mod:`.funnel`: the category sizes of the cleaning funnel, and the kinds of dirt;
* :mod:`.demand`: the origin-destination pattern of the trips (the published counts, a gravity model);
* :mod:`.trips`: the fields of a clean trip record (distance, time, fare, surcharges);
* :mod:`.dates`: the calendar of a month (table, weekend and late days; the days around it);
* :mod:`.plan`: the categories spread over the days of the month;
* :mod:`.profile`: the measured hour-of-day profile of the weekday outside the window;
* :mod:`.month`: each day's rows, written into the month's parquet file.

:mod:`.measure_profile` is not used by :func:`generate`: it measured ``hourly_profile.csv`` on
``../shared/data/real`` and is how to measure it again.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.errors import UserError
from pipeline import geo
from pipeline.samplecity.dates import CALIBRATED, FIRST_MONTH, MonthCalendar
from pipeline.samplecity.demand import (
    GRAVITY_LENGTH_MI, UNPUBLISHED_MAX_TRIPS, build_zone_model, centroids,
)
from pipeline.samplecity.funnel import Categories, category_sizes
from pipeline.samplecity.geometry import FREE_SEEDS, FT_PER_MI, target_positions
from pipeline.samplecity.lookup import ISOLATED, id_index, write_lookup
from pipeline.samplecity import hvfhv
from pipeline.samplecity.month import Edition, TripFacts, write_trips
from pipeline.samplecity.paper import (
    CALIBRATED_MONTH, CALIBRATED_YEAR, FULL_MONTH_ROWS, PAPER_ARRIVALS_10H, TABLE_HOURS, paper_distance_table,
    paper_funnel, paper_trip_counts,
)
from pipeline.samplecity.plan import MonthPlan, expected_funnel, late_day_rows, plan_month
from pipeline.samplecity.shapefile import write_zones, zone_features

__all__ = ["generate", "generate_months"]

#: The generator's version, in the download manifest's facts: raised whenever the same arguments
#: give other files (docs/data.md lists what each version changed).
GENERATOR_VERSION = "2.1"
#: The smallest month accepted (a floor, not a calibration): at 10,000 rows every category is
#: scaled to 3.4% and the rarest ones are down to a few rows (the table's smallest zone 5, the
#: rarest dirt kind 3), which still lets every step of the funnel be checked.
MIN_ROWS = 10_000
LAST_YEAR = 2100  # as data.year
#: The parameter that sets a month's rows, per service (as messages name it).
ROWS_PARAM = {"yellow": "data.sample_rows", "fhvhv": "data.sample_rows_fhvhv"}
STREAMS = ("zones", "model", "plan", "trips")  # one spawned SeedSequence child each, in this order


def _check_args(out_dir: Path, rows: object, seed: object, months: list, param: str,
                service: str = "yellow") -> Path:
    for year, month in months:
        if isinstance(year, bool) or not isinstance(year, int) or not isinstance(month, int) \
                or not 1 <= month <= 12 or not FIRST_MONTH <= (year, month) <= (LAST_YEAR, 12):
            raise UserError(
                f"{param}: the sample city makes the months from {FIRST_MONTH[0]}-{FIRST_MONTH[1]:02d} to "
                f"{LAST_YEAR}-12 (it files strays dated 2008-12-31 and 2009-01-01), got {year}-{month}; "
                "use data.source=tlc (download) or data.source=local for other months"
            )
    if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < MIN_ROWS:
        raise UserError(f"{ROWS_PARAM.get(service, 'data.sample_rows')}: expected an integer of at least "
                        f"{MIN_ROWS:,}, got {rows!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UserError(f"seed: expected a non-negative integer, got {seed!r}")
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise UserError(f"{out_dir}: output directory does not exist")
    return out_dir


def _seeds(seed: int, cal: MonthCalendar | None = None) -> dict[str, np.random.SeedSequence]:
    """The streams of :data:`STREAMS`: the city's (zones, model) from the master seed; a month's (plan,
    trips) from the master seed for the calibrated month, from ``[seed, year, month]`` for any other.

    So a month's file depends on the seed, its month and its rows only, not on the other months:
    December 2019 among several months is the same file as alone.
    """
    entropy = seed if cal is None or cal == CALIBRATED else [seed, cal.year, cal.month]
    return dict(zip(STREAMS, np.random.SeedSequence(entropy).spawn(len(STREAMS))))


def _city(out_dir: Path, seed: int):
    """Write the zone file and the lookup; return the zone features and the zone model (no month in them)."""
    seeds = _seeds(seed)
    gdf = zone_features(np.random.default_rng(seeds["zones"]))
    write_zones(out_dir / "taxi_zones.zip", gdf)
    write_lookup(out_dir / "taxi_zone_lookup.csv")
    zm = build_zone_model(gdf, np.random.default_rng(seeds["model"]))
    return gdf, zm


def _month(path: Path, zm, rows: int, seed: int, cal: MonthCalendar, edition: Edition | None = None):
    """Write the month ``cal``'s trips to ``path`` (in ``edition``'s layout; default the yellow taxis'); return
    its categories, planned dropoffs and trip facts."""
    seeds = _seeds(seed, cal)
    late = None
    if not cal.december:  # the late days at the first three weeks' rates of the full month
        full = category_sizes(FULL_MONTH_ROWS)
        late = round(float(late_day_rows(cal, sum(full.table.values()), full.weekend).sum()))
    cats = category_sizes(rows, late)
    dropoffs = zm.table_counts(cats.table)
    plan = plan_month(cats, dropoffs, np.random.default_rng(seeds["plan"]), cal)
    trips = write_trips(path, zm, plan, seeds["trips"], edition)
    if trips.rows != cats.rows:
        raise RuntimeError(f"sample city wrote {trips.rows} rows for {cal.label}, planned {cats.rows}")
    return cats, plan, dropoffs, trips


def _edition(service: str, zm) -> tuple[Edition | None, dict]:
    """The month's layout for ``service`` (None: the yellow taxis') and what the manifest says of it."""
    if service == "yellow":
        return None, {}
    if service != "fhvhv":
        raise UserError(f"data.service: the sample city makes yellow or fhvhv months, got {service!r}")
    medians = hvfhv.wait_medians(zm)
    edition = Edition(hvfhv.trips_schema(), lambda cols, day, day_seed: hvfhv.hvfhv_table(
        cols, day, zm, medians, hvfhv.day_stream(day_seed)))
    return edition, {"service": service, **hvfhv.facts(zm, medians, paper_distance_table()[0])}


def _yellow_only(facts: dict, service: str) -> dict:
    """The facts without the yellow cleaning funnel's (expected and the paper's) for another service, whose
    rules are not the appendix's."""
    return facts if service == "yellow" else {k: v for k, v in facts.items()
                                              if k not in ("expected_funnel", "paper_funnel")}


def generate(out_dir: Path, *, rows: int, seed: int, year: int = CALIBRATED_YEAR,
             month: int = CALIBRATED_MONTH, service: str = "yellow") -> dict:
    """Write ``trips.parquet``, ``taxi_zones.zip`` and ``taxi_zone_lookup.csv`` into ``out_dir``.

    ``rows`` is the month's row count (``data.sample_rows``; the paper's 6,896,317 by default),
    ``seed`` the master seed; the month is December 2019 (the calibrated one) unless ``year`` and
    ``month`` say otherwise (:mod:`.dates`). The same arguments give byte-identical files. Returns
    the facts for the download manifest: category sizes, the funnel the cleaning stage should find,
    the geometry's residuals and the demand calibration.
    """
    out_dir = _check_args(out_dir, rows, seed, [(year, month)], "data.year/data.month", service)
    cal = MonthCalendar(year, month)
    gdf, zm = _city(out_dir, int(seed))
    edition, edition_facts = _edition(service, zm)
    cats, plan, dropoffs, trips = _month(out_dir / "trips.parquet", zm, int(rows), int(seed), cal, edition)
    month_facts = _month_facts(cats, plan, dropoffs, trips)
    return _yellow_only({**_head(int(rows), int(seed)), **edition_facts, "month": cal.label,
                         "categories": month_facts["categories"], "expected_funnel": month_facts["expected_funnel"],
                         "paper_funnel": paper_funnel(), "geometry": _geometry(gdf), "demand": month_facts["demand"]},
                        service)


def generate_months(out_dir: Path, *, rows: int, seed: int, months: list[tuple[int, int]],
                    trips_dir: str = "trips.parquet", service: str = "yellow") -> dict:
    """Several months: ``taxi_zones.zip`` and ``taxi_zone_lookup.csv`` into ``out_dir``, and each month's
    trips (``rows`` rows each) into ``out_dir/trips_dir/YYYY-MM.parquet``, one month at a time.

    A month's file is the one :func:`generate` writes for it alone. Returns the facts: those of
    the city, and per month (``by_month``) its categories, expected funnel and demand.
    """
    out_dir = _check_args(out_dir, rows, seed, list(months), "data.months", service)
    gdf, zm = _city(out_dir, int(seed))
    edition, edition_facts = _edition(service, zm)
    (out_dir / trips_dir).mkdir()
    by_month = {}
    for year, month in months:
        cal = MonthCalendar(year, month)
        path = out_dir / trips_dir / f"{cal.label}.parquet"
        cats, plan, dropoffs, trips = _month(path, zm, int(rows), int(seed), cal, edition)
        by_month[cal.label] = _yellow_only(_month_facts(cats, plan, dropoffs, trips), service)
    return _yellow_only({**_head(int(rows), int(seed)), **edition_facts, "months": list(by_month),
                         "paper_funnel": paper_funnel(), "geometry": _geometry(gdf), "by_month": by_month}, service)


def _head(rows: int, seed: int) -> dict:
    return {"generator": "pipeline.samplecity", "generator_version": GENERATOR_VERSION, "seed": seed, "rows": rows}


def _geometry(gdf) -> dict:
    _, rec = target_positions()
    ids, D = paper_distance_table()
    lat, lon, _ = centroids(gdf)
    idx = id_index(ids)
    table_error = float(np.abs(geo.paper_distance_miles(lat[idx], lon[idx]) - D).max())
    target_lat = np.array([rec.lat[rec.ids.index(z)] for z in ids])
    target_lon = np.array([rec.lon[rec.ids.index(z)] for z in ids])
    centroid_error_ft = float(geo.haversine_miles(lat[idx], lon[idx], target_lat, target_lon).max() * FT_PER_MI)
    return {
        "embedding_residual_mi": rec.embedding_residual_mi,
        "recovered_table_residual_mi": rec.table_residual_mi,
        "sample_table_residual_mi": table_error,
        "centroid_error_ft": centroid_error_ft,
        "features": len(gdf),
        "manhattan_component_zones": len(FREE_SEEDS) + len(ids),
        "isolated_zones": list(ISOLATED),
    }


def _month_facts(cats: Categories, plan: MonthPlan, dropoffs: dict[int, np.ndarray], trips: TripFacts) -> dict:
    pub_ids, published_trips, published = paper_trip_counts()
    planned = np.array([dropoffs[z][id_index(pub_ids)] for z in pub_ids])  # among the 63 zones
    return {
        "categories": {
            "outside_window": cats.outside_window,
            "not_manhattan": cats.not_manhattan,
            "dirty": dict(cats.dirty),
            "clean_table_weekdays": sum(cats.table.values()),
            "clean_weekend_dec1to21": cats.weekend,  # other months: of days 1-21
            "clean_dec22to31": cats.holiday,         # other months: of the 22nd to the end
        },
        "expected_funnel": expected_funnel(cats, plan),
        "demand": {
            "published_pairs": int(published.sum()),
            "published_pairs_exact": int((planned == published_trips)[published].sum()),
            "max_unpublished_pair_trips": int(planned[~published].max()),
            "unpublished_pair_cap": UNPUBLISHED_MAX_TRIPS,
            "gravity_length_mi": GRAVITY_LENGTH_MI,
            "top20_trips": trips.top20_trips,
            "expected_arrivals_10h": trips.top20_trips * 10 / TABLE_HOURS,
            "paper_arrivals_10h": PAPER_ARRIVALS_10H,
            "intrazonal_share_weekdays": trips.intrazonal_table / max(trips.table_rows, 1),
        },
    }
