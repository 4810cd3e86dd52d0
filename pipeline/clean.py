"""Stage ``clean``: the appendix's filters as lazy polars expressions, one streaming pass over each month.

Steps, in the order of the paper's funnel (each keeps the rows of the previous):

``raw``            every row of the month's file
``window``         pickup time of day in the span of ``demand.bins``, from the first bin's start
                   (inclusive) to the last bin's end (exclusive): the paper's 8-9 AM by default
``manhattan``      pickup and dropoff zone both in ``borough`` (by the zone lookup)
``clean``          all of the rules below (a null in any tested column fails its rule)
``before_holiday`` pickup date before ``clean.holiday_cutoff``
``weekdays``       pickup day of week in ``clean.weekdays`` (Monday = 0): the modelling set

Cleaning rules (``clean`` step), each a parameter: trip time (dropoff - pickup)
in ``trip_time_s`` and distance in ``distance_mi`` (both inclusive), fare and
total > 0, ``RatecodeID`` in ``ratecodes``, passengers in ``passengers``, the
mandated ``mta_tax``, ``improvement_surcharge`` and ``congestion_surcharge``
values, and the pickup inside the file's month (TLC files carry a few stray
pickups from other months and years). Money is compared in whole cents.

High Volume FHV months (``data.service: fhvhv``, which the download manifest records) take the
rules of :mod:`pipeline.clean_fhvhv` in the ``clean`` step, and every step reads the arrival time:
the pickup, or the request with ``demand.arrival_time: request``; the modelling set's ``pickup`` is
then the request time. Their funnel names the service, the clock, each month's layout and the rules a
layout cannot apply (:mod:`common.contracts.modelling_set`); a yellow funnel names none of them.

Outputs: ``data/clean/trips.parquet`` (the modelling set, sorted),
``results/clean/funnel.json`` (``{"steps": [{"name", "rows"}...], "rules": ...}``;
``rules`` counts, among the rows entering ``clean``, those failing each rule; a
row may fail several) and ``results/clean/daily_counts.csv`` (rows passing
``clean`` per pickup date: the paper's histogram of trip dates) and ``results/clean/waits.json``
(with ``demand.arrival_time: request``, the modelling set's wait to pickup per zone,
:mod:`common.contracts.waits`; otherwise a document saying there is none).

Several months (``data.months``; the download manifest lists them) are cleaned one at a time
(:func:`run_months`): each month's file gets its own streaming pass, its window rows are
filtered in memory and dropped before the next month is read, and its modelling-set rows are
appended to the output (:class:`KeptSink`; a month's rows, sorted, all lie in that month, so
the months one after the other are the sorted set). Memory is so bounded by one month's window
rows, not by the whole input or the whole modelling set. Each month's ``in_month`` rule is its
own month. The funnel's ``steps`` and ``rules`` are then the totals,
``months`` lists the months and ``by_month`` holds each month's ``steps`` and ``rules``; with
one month the funnel has ``month`` instead of those three.

A step that leaves no rows (January 2019, before the congestion surcharge, loses
every row to ``clean.congestion_surcharge``) is a :class:`~common.errors.UserError`
naming the step, or the rule and the values it expected and found; the funnel is
still written, as the diagnosis (see :func:`main`).
"""

from __future__ import annotations

import datetime as dt
import itertools
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import polars as pl

from common import paths
from common.errors import UserError, run_main
from common.io import atomic_outputs, prepare_outputs, read_json, write_json
from common.contracts import modelling_set
from common.contracts import waits as waits_contract
from common.contracts.demand_model import DAY_S
from common.params import load
from pipeline import clean_fhvhv, schema, waits
from pipeline.schema import CleanParams, CleanView, DemandParams, clock_seconds, month_label
from pipeline.rules import Reading, Rule, in_month, kept_columns
from pipeline.tlc import (borough_ids, manifest_months, manifest_service, origin_label, read_lookup, scan_trips,
                          trips_names)

#: Why a run has no waits to pickup (:mod:`common.contracts.waits`).
NO_WAITS = ("the wait to pickup (on_scene_datetime - request_datetime) is counted with demand.arrival_time: request "
            "(High Volume FHV, 24-column layout) only")
STEPS = ("raw", "window", "manhattan", "clean", "before_holiday", "weekdays")
OUTPUT_COLUMNS = paths.CLEAN_COLUMNS
FOUND_VALUES = 3  # most frequent failing values an empty-step message quotes per rule
MOST_FAILED_RULES = 3  # rules it names when no single rule removed every row


class EmptyStep(UserError):
    """A funnel step left no rows; carries the funnel, the diagnosis :func:`main` still writes."""

    def __init__(self, message: str, funnel: dict):
        super().__init__(message)
        self.funnel = funnel


def _cents(col: str) -> pl.Expr:
    return (pl.col(col) * 100).round(0).cast(pl.Int64)


def _in_cents(col: str, allowed: list[float]) -> pl.Expr:
    return _cents(col).is_in([round(a * 100) for a in allowed])


def rule_specs(p: CleanParams, year: int, month: int, month_param: str = "data.year/data.month") -> dict[str, Rule]:
    """The named cleaning rules (the module docstring's list); ``month_param`` names the month's parameter."""
    trip_s = (pl.col("tpep_dropoff_datetime") - pl.col("tpep_pickup_datetime")).dt.total_seconds()
    col = pl.col
    return {
        "trip_time": Rule(trip_s.is_between(*p.trip_time_s, closed="both"), "clean.trip_time_s",
                          f"dropoff - pickup in {p.trip_time_s} s", trip_s),
        "distance": Rule(col("trip_distance").is_between(*p.distance_mi, closed="both"), "clean.distance_mi",
                         f"trip_distance in {p.distance_mi} mi", col("trip_distance")),
        # No parameter sets these two: they are the appendix's own.
        "fare_positive": Rule(col("fare_amount") > 0, "the rule fare_positive", "fare_amount > 0",
                              col("fare_amount")),
        "total_positive": Rule(col("total_amount") > 0, "the rule total_positive", "total_amount > 0",
                               col("total_amount")),
        "ratecode": Rule(col("RatecodeID").is_in([float(r) for r in p.ratecodes]), "clean.ratecodes",
                         f"RatecodeID in {p.ratecodes}", col("RatecodeID")),
        "passengers": Rule(col("passenger_count").is_between(*p.passengers, closed="both"),
                           "clean.passengers", f"passenger_count in {p.passengers}", col("passenger_count")),
        **{name: Rule(_in_cents(name, allowed), f"clean.{name}", f"{name} in {allowed}", col(name))
           for name, allowed in (("mta_tax", p.mta_tax), ("improvement_surcharge", p.improvement_surcharge),
                                 ("congestion_surcharge", p.congestion_surcharge))},
        "in_month": in_month(YELLOW_ARRIVAL, year, month, month_param),
    }


def rules(p: CleanParams, year: int, month: int) -> dict[str, pl.Expr]:
    """The named cleaning rules as boolean expressions (null counts as a failure)."""
    return tests_of(rule_specs(p, year, month))


def tests_of(specs: dict[str, Rule]) -> dict[str, pl.Expr]:
    return {name: r.test.fill_null(False) for name, r in specs.items()}


YELLOW_ARRIVAL = "tpep_pickup_datetime"


def yellow_reading(p: CleanParams, path: Path, label: str, year: int, month: int, month_param: str) -> Reading:
    """One month's yellow file as clean reads it: the appendix's rules, the pickup as the arrival."""
    trip_s = (pl.col("tpep_dropoff_datetime") - pl.col(YELLOW_ARRIVAL)).dt.total_seconds()
    return Reading(scan_trips(path, label), YELLOW_ARRIVAL, rule_specs(p, year, month, month_param),
                   kept_columns(YELLOW_ARRIVAL, "tpep_dropoff_datetime", trip_s, pl.col("trip_distance")))


def open_month(p: CleanParams, f: "MonthFile", month_param: str, service: str, arrival_time: str) -> Reading:
    """The :class:`~pipeline.rules.Reading` of one month's file of ``service`` (data/raw's manifest says which)."""
    if service == "fhvhv":
        return clean_fhvhv.reading(p.fhvhv, f.path, f.label, f.year, f.month, month_param, arrival_time)
    if arrival_time != "pickup":
        raise UserError(f"{f.label}: demand.arrival_time is {arrival_time!r}, which only the High Volume FHV "
                        "records have (request_datetime); this is a yellow-taxi month (data.service: yellow): set "
                        "data.service: fhvhv or demand.arrival_time: pickup")
    return yellow_reading(p, f.path, f.label, f.year, f.month, month_param)


#: The bins whose span clean keeps when no other is given: the paper's one 8-9 AM bin (the default).
PAPER_BINS = DemandParams(bins=schema.PAPER_BINS, arrival_time="pickup")
PAPER_SPAN = tuple(PAPER_BINS.span)


def _time_of_day(seconds: int) -> dt.time:
    return dt.time(seconds // 3600, seconds % 3600 // 60, seconds % 60)


def span_mask(span: tuple[str, str], arrival: str = YELLOW_ARRIVAL) -> pl.Expr:
    """Arrival (pickup) time of day in [start, end) (``end`` may be 24:00, which no time of day reaches)."""
    start, end = (clock_seconds(x) for x in span)
    tod = pl.col(arrival).dt.time()
    if end == DAY_S:
        return (tod >= _time_of_day(start)).fill_null(False)
    return tod.is_between(_time_of_day(start), _time_of_day(end), closed="left").fill_null(False)


def step_masks(p: CleanParams, zone_ids: list[int], year: int, month: int,
               span: tuple[str, str] = PAPER_SPAN, reading: Reading | None = None) -> dict[str, pl.Expr]:
    """Cumulative boolean masks, one per funnel step; ``span``: the arrival times of day kept; ``reading``: the
    file's arrival column and rules (default: a yellow file's)."""
    arrival = reading.arrival if reading is not None else YELLOW_ARRIVAL
    pickup = pl.col(arrival)
    window = span_mask(span, arrival)
    borough = (pl.col("PULocationID").is_in(zone_ids) & pl.col("DOLocationID").is_in(zone_ids)).fill_null(False)
    tests = tests_of(reading.specs) if reading is not None else rules(p, year, month)
    clean = pl.all_horizontal(list(tests.values()))
    cutoff = dt.date.fromisoformat(p.holiday_cutoff)
    before = (pickup.dt.date() < cutoff).fill_null(False)
    weekday = (pickup.dt.weekday() - 1).is_in(p.weekdays).fill_null(False)  # polars: Monday = 1
    masks = {"raw": pl.lit(True)}
    acc = pl.lit(True)
    for name, cond in zip(STEPS[1:], (window, borough, clean, before, weekday)):
        acc = acc & cond
        masks[name] = acc
    return masks


SORT_KEYS = ["pickup", "PULocationID", "DOLocationID", "dropoff", "trip_distance"]  # of the modelling set


class KeptSink:
    """Writes the modelling set to ``path`` month by month, as :func:`run_months` makes it.

    One month is written in one call (``DataFrame.write_parquet``, zstd, with statistics);
    several are appended to one parquet file (pyarrow's writer, zstd, with statistics), each
    month's rows as they come, so only one month's rows are in memory. Nothing is written if the
    block fails.
    """

    def __init__(self, path: Path):
        self.path, self.pending, self.writer, self.rows = Path(path), None, None, 0

    def __call__(self, frame: pl.DataFrame) -> None:
        self.rows += frame.height
        if self.pending is None and self.writer is None:
            self.pending = frame
            return
        import pyarrow.parquet as pq

        if self.writer is None:
            first = self.pending.to_arrow()
            self.writer = pq.ParquetWriter(self.path, first.schema, compression="zstd", write_statistics=True)
            self.writer.write_table(first)
            self.pending = None
        self.writer.write_table(frame.to_arrow())

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.writer is not None:
            self.writer.close()
        elif self.pending is not None and exc_type is None:
            self.pending.write_parquet(self.path, compression="zstd", statistics=True)
        self.pending = None


@dataclass(frozen=True)
class MonthFile:
    """One month's trips file: its month, where it is, and how messages name it."""

    year: int
    month: int
    path: Path
    label: str

    @property
    def name(self) -> str:
        return month_label(self.year, self.month)


@dataclass
class MonthResult:
    """What :func:`clean_month` keeps of one month: the modelling-set rows, its funnel counts, its daily
    counts, and why a step left no rows (None if every step kept some)."""

    kept: pl.DataFrame | None  # sorted (None once given to a sink)
    steps: list[dict]
    rules: list[dict]
    daily: pl.DataFrame
    empty: str | None
    meta: dict  # the reading's (the HVFHV layout, the rules it could not apply); empty for a yellow month
    waits: pl.DataFrame | None = None  # trips per pickup zone and wait (pipeline.waits), on the request clock


def window_rows(lf: pl.LazyFrame, window: pl.Expr, label: str) -> tuple[int, pl.DataFrame]:
    """One streaming pass over a month's file: its row count, and its rows in the window (about 4%).

    The reader decodes the other columns for the window's rows only; the rest of the stage works
    on these rows in memory, so a month's window rows are what bounds the stage's memory.
    """
    try:
        # Without common-subplan elimination: it would cache the shared scan-and-rename whole, every
        # row of the month in memory (docs/performance.md, benchmarks/bench_pipeline.py).
        raw, rows = pl.collect_all([lf.select(pl.len()), lf.filter(window)], engine="streaming",
                                   optimizations=pl.QueryOptFlags(comm_subplan_elim=False))
    except pl.exceptions.PolarsError as exc:
        raise UserError(f"{label}: could not be read: {exc}") from None
    return int(raw.item()), rows


def clean_month(p: CleanParams, zone_ids: list[int], f: MonthFile, borough: str, lookup_label: str,
                month_param: str = "data.year/data.month", span: tuple[str, str] = PAPER_SPAN,
                service: str = "yellow", arrival_time: str = "pickup") -> MonthResult:
    """The funnel of one month's file: read its window rows (:func:`window_rows`), apply the steps."""
    reading = open_month(p, f, month_param, service, arrival_time)
    masks = step_masks(p, zone_ids, f.year, f.month, span, reading)
    rule_exprs = tests_of(reading.specs)
    entering_clean = masks["manhattan"]
    raw, window = window_rows(reading.frame, masks["window"], f.label)
    lf = window.lazy()
    counts_q = lf.select(
        pl.lit(raw, dtype=pl.Int64).alias("raw"),
        *(m.sum().alias(name) for name, m in masks.items() if name != "raw"),
        *((entering_clean & ~r).sum().alias(f"rule:{name}") for name, r in rule_exprs.items()),
    )
    pickup = pl.col(reading.arrival)
    daily_q = (
        lf.filter(masks["clean"])
        .group_by(pickup.dt.date().alias("date"))
        .agg(pl.len().alias("rows"))
        .sort("date")
    )
    kept_q = lf.filter(masks["weekdays"]).select(reading.kept)
    queries = [counts_q, daily_q, kept_q]
    if reading.wait is not None:  # the modelling set's waits to pickup
        queries.append(waits.month_counts(lf.filter(masks["weekdays"]), reading.wait))
    counts, daily, kept, *month_waits = pl.collect_all(queries)
    kept = kept.sort(SORT_KEYS)
    row = counts.row(0, named=True)
    steps = [{"name": name, "rows": int(row[name])} for name in STEPS]
    failed = [{"name": name, "failed": int(row[f"rule:{name}"])} for name in rule_exprs]
    empty = _empty_step_reason({"steps": steps, "rules": failed}, lf, entering_clean, p, borough, lookup_label,
                               f.year, f.month, month_param, span, reading.specs)
    return MonthResult(kept, steps, failed, daily, empty, reading.meta, month_waits[0] if month_waits else None)


def run(p: CleanParams, borough: str, trips_path, lookup_path, year: int, month: int,
        trips_label: str | None = None, lookup_label: str | None = None, demand: DemandParams = PAPER_BINS,
        service: str = "yellow"):
    """Apply the filters to one month's file; return (modelling-set frame, funnel dict, daily counts frame).

    ``demand`` holds the time bins, whose span is the pickup time of day kept. Messages name the
    files by their labels (default: the paths). A step that leaves no rows raises
    :class:`EmptyStep`, which carries the funnel.
    """
    f = MonthFile(year, month, Path(trips_path), trips_label or str(trips_path))
    return run_months(p, borough, [f], lookup_path, lookup_label, demand=demand, service=service)


def run_months(p: CleanParams, borough: str, files: list[MonthFile], lookup_path, lookup_label: str | None = None,
               sink: KeptSink | None = None, demand: DemandParams = PAPER_BINS, service: str = "yellow",
               wait_counts: list | None = None):
    """:func:`run` over several months' files, one month at a time: (modelling set, funnel, daily counts).

    Each month goes through :func:`clean_month` on its own, so the stage holds one month's window
    rows at a time; ``files`` are in month order. Each month's modelling-set rows are sorted and
    lie in their month (the ``in_month`` rule), so the months' rows one after the other are the
    sorted modelling set: given a ``sink``, each month's rows go to it as soon as they are made
    and are not kept (the modelling set returned is then None), so memory holds one month's
    rows, not all of them; without one they are concatenated. The funnel of one month is the
    one-month funnel of the module docstring; of several, its ``steps`` and ``rules`` are the
    totals and ``by_month`` has each month's. The funnel's ``window`` is the span of
    ``demand.bins``; with several bins it lists them too (``bins``), for the stages after clean
    (one bin is the window itself, so a one-bin funnel lists none). A step that leaves no rows in
    any month raises :class:`EmptyStep` naming that month's file (the first such), after every
    month is counted, so the funnel is complete. Given a list ``wait_counts``, each month's waits to pickup
    (on the request clock; :func:`pipeline.waits.month_counts`) are appended to it.
    """
    lookup_label = lookup_label or str(lookup_path)
    lookup = read_lookup(lookup_path, lookup_label)
    zone_ids = borough_ids(lookup, borough, lookup_label)
    month_param = "data.year/data.month" if len(files) == 1 else "data.months"
    span, bins = tuple(demand.span), demand.bins
    results = []
    for f in files:
        r = clean_month(p, zone_ids, f, borough, lookup_label, month_param, span, service, demand.arrival_time)
        if sink is not None:
            sink(r.kept)
            r.kept = None
        if wait_counts is not None and r.waits is not None:
            wait_counts.append(r.waits)
        results.append(r)
    meta = {"borough": borough, "window": list(span), **({"bins": bins} if len(bins) > 1 else {}),
            "weekdays": list(p.weekdays), "holiday_cutoff": p.holiday_cutoff,
            **_service_meta(p, service, demand.arrival_time, files, results)}
    if len(files) == 1:
        (r,) = results
        funnel = {"steps": r.steps, "rules": r.rules, "month": files[0].name, **meta}
    else:
        funnel = {
            "steps": _total(r.steps for r in results), "rules": _total(r.rules for r in results),
            "months": [f.name for f in files],
            "by_month": [{"month": f.name, "steps": r.steps, "rules": r.rules} for f, r in zip(files, results)],
            **meta,
        }
    for f, r in zip(files, results):
        if r.empty:
            raise EmptyStep(f"{f.label}: {r.empty}", funnel)
    kept = None
    if sink is None:
        kept = results[0].kept if len(results) == 1 else pl.concat([r.kept for r in results])
    daily = results[0].daily if len(results) == 1 else pl.concat([r.daily for r in results]).sort("date")
    daily = daily.with_columns(
        (pl.col("date").dt.weekday() - 1).cast(pl.Int8).alias("day_of_week"),
        (pl.col("date") < dt.date.fromisoformat(p.holiday_cutoff)).alias("before_holiday"),
    )
    return kept, funnel, daily


def _service_meta(p: CleanParams, service: str, arrival_time: str, files: list[MonthFile],
                  results: list[MonthResult]) -> dict:
    """What the funnel says of the service beyond the yellow funnel's keys: nothing for yellow (the default run's
    funnel is the one it always was), else the service, the arrival clock, each month's layout, the companies
    kept and the rules a layout could not apply."""
    if service == "yellow":
        return {}
    layouts = {f.name: r.meta["layout"] for f, r in zip(files, results)}
    skipped = {f"{s['name']}|{s['why']}": s for r in results for s in r.meta["not_applied"]}
    return {**modelling_set.fields(modelling_set.Provenance(service, arrival_time, layouts)),
            "companies": list(p.fhvhv.companies), "not_applied": list(skipped.values())}


def _total(parts) -> list[dict]:
    """The sum over months of lists of ``{"name", <count>}`` in the same order."""
    parts = list(parts)
    key = next(k for k in parts[0][0] if k != "name")
    return [{"name": items[0]["name"], key: sum(i[key] for i in items)} for items in zip(*parts)]


def _empty_step_reason(funnel: dict, window: pl.LazyFrame, entering_clean: pl.Expr, p: CleanParams,
                       borough: str, lookup_label: str, year: int, month: int,
                       month_param: str = "data.year/data.month", span: tuple[str, str] = PAPER_SPAN,
                       specs: dict[str, Rule] | None = None) -> str | None:
    """Why the first step that left no rows did, naming its parameter; None if every step kept some."""
    steps = funnel["steps"]
    if steps[0]["rows"] == 0:
        return "the trips file has no rows"
    prev, step = next(((a, b) for a, b in itertools.pairwise(steps) if b["rows"] == 0), (None, None))
    if step is None:
        return None
    head = f"no rows left after step '{step['name']}' ({prev['rows']} rows entered it)"
    if step["name"] == "clean":
        specs = specs if specs is not None else rule_specs(p, year, month, month_param)
        return f"{head}: {_clean_reason(funnel, window, entering_clean, specs)}"
    why = {
        "window": f"no pickup time of day in the span {list(span)} of demand.bins (start inclusive, "
                  "end exclusive)",
        "manhattan": f"no trip with pickup and dropoff both in borough '{borough}' (param borough; zones of "
                     f"{lookup_label})",
        "before_holiday": f"no pickup before clean.holiday_cutoff {p.holiday_cutoff}",
        "weekdays": f"no pickup on clean.weekdays {list(p.weekdays)} (Monday = 0)",
    }[step["name"]]
    where = "data.year, data.month" if month_param == "data.year/data.month" else month_param
    return f"{head}: {why}; check that the file is the month {year}-{month:02d} ({where})"


def _clean_reason(funnel: dict, window: pl.LazyFrame, entering: pl.Expr, specs: dict[str, Rule]) -> str:
    """The rule(s) that removed the last rows entering ``clean``, with the values they expected and found."""
    failed = {r["name"]: r["failed"] for r in funnel["rules"]}
    entered = next(s["rows"] for s in funnel["steps"] if s["name"] == "manhattan")
    every = [name for name, n in failed.items() if n == entered]
    if every:
        return "every row fails " + "; and ".join(_rule_detail(window, entering, specs[n]) for n in every)
    # No single rule removed them all: name the ones that removed the most (rows may fail several).
    worst = sorted((n for n in failed if failed[n]), key=lambda n: -failed[n])[:MOST_FAILED_RULES]
    return "no row passes every rule; the most failed: " + "; ".join(
        f"{_rule_detail(window, entering, specs[n])} by {_rows(failed[n])}" for n in worst
    )


def _rule_detail(window: pl.LazyFrame, entering: pl.Expr, rule: Rule) -> str:
    """``param (expected ..., found v (n rows), ...)``: the commonest values among the rows it removes."""
    found = (
        window.filter(entering & ~rule.test.fill_null(False))
        .group_by(rule.value.alias("value"))
        .agg(pl.len().alias("rows"))
        .sort(["rows", "value"], descending=[True, False], nulls_last=True)
        .head(FOUND_VALUES)
        .collect()
    )
    values = ", ".join(f"{'null' if v is None else v} ({_rows(n)})" for v, n in found.iter_rows())
    return f"{rule.param} (expected {rule.expected}, found {values})"


def _rows(n: int) -> str:
    return f"{n} row" if n == 1 else f"{n} rows"


def write_funnel_only(funnel: dict) -> None:
    """Write the funnel of a month that a step emptied; the stage's other outputs stay as they were.

    The funnel is the diagnosis, so it is written although the stage fails: it alone is replaced
    (one file, atomically). No modelling set of no rows is written (fit would then fail far from
    the cause), so trips.parquet and daily_counts.csv stay as the last successful run left them.
    That mix is never taken for a result: DVC records nothing for a failed stage, so ``dvc status``
    shows clean as changed and the next ``dvc repro`` runs it again.
    """
    with atomic_outputs(paths.FUNNEL) as (t_funnel,):
        write_json(t_funnel, funnel)


def month_files(manifest: dict) -> list[MonthFile]:
    """The months' trips files of data/raw, as the download manifest lists them (:func:`pipeline.tlc.trips_names`)."""
    months = manifest_months(manifest)
    out = []
    for (year, month), name in zip(months, trips_names(months)):
        path = paths.RAW_DIR / name
        out.append(MonthFile(year, month, path, origin_label(path, manifest)))
    return out


def main(argv: list[str] | None = None) -> None:
    params = load(CleanView)
    manifest = read_json(paths.RAW_MANIFEST)
    outputs = (paths.CLEAN_TRIPS, paths.FUNNEL, paths.DAILY_COUNTS, waits_contract.PATH)
    prepare_outputs(*outputs)  # completes a killed run's replacement first: the funnel-only write must not mix
    try:
        with atomic_outputs(*outputs) as (t_trips, t_funnel, t_daily, t_waits):
            wait_counts: list = []
            with KeptSink(t_trips) as sink:  # the modelling set written month by month
                _, funnel, daily = run_months(
                    params.clean, params.borough, month_files(manifest), paths.RAW_LOOKUP,
                    lookup_label=origin_label(paths.RAW_LOOKUP, manifest), sink=sink,
                    demand=params.demand, service=manifest_service(manifest), wait_counts=wait_counts,
                )
            write_json(t_funnel, funnel)
            daily.write_csv(t_daily)
            waits_contract.write(t_waits, waits.summarise(wait_counts) if wait_counts else None, NO_WAITS)
    except EmptyStep as exc:  # nothing of the block was kept; the funnel alone is written, as the diagnosis
        write_funnel_only(exc.funnel)
        raise UserError(f"{exc}; funnel written to {paths.FUNNEL}") from None
    print(funnel_table(funnel), file=sys.stderr)


def funnel_table(funnel: dict) -> str:
    """The funnel as text: rows after each step, per month and in total when there are several."""
    parts = funnel.get("by_month", [])
    head = "".join(f"{m['month']:>11}" for m in parts) + (f"{'total':>11}" if parts else "")
    prov = modelling_set.of(funnel)
    lines = [f"{'':>15}  {head}"] if parts else []
    if prov != modelling_set.DEFAULT:
        lines.insert(0, f"{prov.service} trips, arrival clock {prov.arrival_time}")
    for i, s in enumerate(funnel["steps"]):
        per = "".join(f"{m['steps'][i]['rows']:>11,}" for m in parts)
        lines.append(f"{s['name']:>15}: {per}{s['rows']:>{11 if parts else 10},}")
    lines += [f"not applied: {s['param']} ({s['why']})" for s in funnel.get("not_applied", [])]
    return "\n".join(lines)


if __name__ == "__main__":
    run_main(main)
