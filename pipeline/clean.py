"""Stage ``clean``: the appendix's filters as lazy polars expressions, one streaming pass over the month.

Steps, in the order of the paper's funnel (each keeps the rows of the previous):

``raw``            every row of the month's file
``window``         pickup time of day in ``clean.window`` (start inclusive, end exclusive)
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

Outputs: ``data/clean/trips.parquet`` (the modelling set, sorted),
``results/clean/funnel.json`` (``{"steps": [{"name", "rows"}...], "rules": ...}``;
``rules`` counts, among the rows entering ``clean``, those failing each rule; a
row may fail several) and ``results/clean/daily_counts.csv`` (rows passing
``clean`` per pickup date: the paper's histogram of trip dates).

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

import polars as pl

import config as params_mod
from common import paths
from common.errors import UserError, run_main
from common.io import atomic_outputs, prepare_outputs, read_json, write_json
from pipeline.schema import CleanParams
from pipeline.tlc import borough_ids, origin_label, read_lookup, scan_trips

STEPS = ("raw", "window", "manhattan", "clean", "before_holiday", "weekdays")
OUTPUT_COLUMNS = (
    "pickup", "dropoff", "PULocationID", "DOLocationID", "trip_time_s", "trip_distance", "date", "day_of_week",
)
FOUND_VALUES = 3  # most frequent failing values an empty-step message quotes per rule
MOST_FAILED_RULES = 3  # rules it names when no single rule removed every row


class EmptyStep(UserError):
    """A funnel step left no rows; carries the funnel, the diagnosis :func:`main` still writes."""

    def __init__(self, message: str, funnel: dict):
        super().__init__(message)
        self.funnel = funnel


@dataclass(frozen=True)
class Rule:
    """A cleaning rule: its test, and how an empty-step message names it."""

    test: pl.Expr      # true for a row that passes (null: see :func:`rules`)
    param: str         # the parameter that sets it (or "the rule <name>" for a fixed one)
    expected: str      # what it admits, in the file's column names
    value: pl.Expr     # the value it tests, quoted as "found"


def _cents(col: str) -> pl.Expr:
    return (pl.col(col) * 100).round(0).cast(pl.Int64)


def _in_cents(col: str, allowed: list[float]) -> pl.Expr:
    return _cents(col).is_in([round(a * 100) for a in allowed])


def rule_specs(p: CleanParams, year: int, month: int) -> dict[str, Rule]:
    """The named cleaning rules (the module docstring's list)."""
    trip_s = (pl.col("tpep_dropoff_datetime") - pl.col("tpep_pickup_datetime")).dt.total_seconds()
    month_start = dt.datetime(year, month, 1)
    month_end = dt.datetime(year + month // 12, month % 12 + 1, 1)
    pickup = pl.col("tpep_pickup_datetime")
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
        "in_month": Rule((pickup >= month_start) & (pickup < month_end), "data.year/data.month",
                         f"tpep_pickup_datetime in {year}-{month:02d}", pickup.dt.strftime("%Y-%m")),
    }


def rules(p: CleanParams, year: int, month: int) -> dict[str, pl.Expr]:
    """The named cleaning rules as boolean expressions (null counts as a failure)."""
    return {name: r.test.fill_null(False) for name, r in rule_specs(p, year, month).items()}


def step_masks(p: CleanParams, zone_ids: list[int], year: int, month: int) -> dict[str, pl.Expr]:
    """Cumulative boolean masks, one per funnel step."""
    start, end = p.window_times
    pickup = pl.col("tpep_pickup_datetime")
    window = pickup.dt.time().is_between(start, end, closed="left").fill_null(False)
    borough = (pl.col("PULocationID").is_in(zone_ids) & pl.col("DOLocationID").is_in(zone_ids)).fill_null(False)
    clean = pl.all_horizontal(list(rules(p, year, month).values()))
    cutoff = dt.date.fromisoformat(p.holiday_cutoff)
    before = (pickup.dt.date() < cutoff).fill_null(False)
    weekday = (pickup.dt.weekday() - 1).is_in(p.weekdays).fill_null(False)  # polars: Monday = 1
    masks = {"raw": pl.lit(True)}
    acc = pl.lit(True)
    for name, cond in zip(STEPS[1:], (window, borough, clean, before, weekday)):
        acc = acc & cond
        masks[name] = acc
    return masks


def run(p: CleanParams, borough: str, trips_path, lookup_path, year: int, month: int,
        trips_label: str | None = None, lookup_label: str | None = None):
    """Apply the filters; return (modelling-set frame, funnel dict, daily counts frame).

    Messages name the files by their labels (default: the paths). A step that
    leaves no rows raises :class:`EmptyStep`, which carries the funnel.
    """
    trips_label, lookup_label = trips_label or str(trips_path), lookup_label or str(lookup_path)
    lookup = read_lookup(lookup_path, lookup_label)
    zone_ids = borough_ids(lookup, borough, lookup_label)
    lf = scan_trips(trips_path, trips_label)
    masks = step_masks(p, zone_ids, year, month)
    rule_exprs = rules(p, year, month)
    entering_clean = masks["manhattan"]

    # One streaming pass over the month keeps only the window's rows (about 4%: the
    # reader decodes the other columns for those rows only); the rest is in memory.
    try:
        # Without common-subplan elimination: it would cache the shared scan-and-rename whole, every
        # row of the month in memory (770 MiB peak on the sample month instead of 160; benchmarks/).
        raw, window = pl.collect_all([lf.select(pl.len()), lf.filter(masks["window"])], engine="streaming",
                                     optimizations=pl.QueryOptFlags(comm_subplan_elim=False))
    except pl.exceptions.PolarsError as exc:
        raise UserError(f"{trips_label}: could not be read: {exc}") from None
    lf = window.lazy()
    counts_q = lf.select(
        pl.lit(raw.item(), dtype=pl.Int64).alias("raw"),
        *(m.sum().alias(name) for name, m in masks.items() if name != "raw"),
        *((entering_clean & ~r).sum().alias(f"rule:{name}") for name, r in rule_exprs.items()),
    )
    pickup = pl.col("tpep_pickup_datetime")
    daily_q = (
        lf.filter(masks["clean"])
        .group_by(pickup.dt.date().alias("date"))
        .agg(pl.len().alias("rows"))
        .sort("date")
    )
    kept_q = lf.filter(masks["weekdays"]).select(
        pickup.alias("pickup"),
        pl.col("tpep_dropoff_datetime").alias("dropoff"),
        pl.col("PULocationID").cast(pl.Int32),
        pl.col("DOLocationID").cast(pl.Int32),
        (pl.col("tpep_dropoff_datetime") - pickup).dt.total_seconds().cast(pl.Int32).alias("trip_time_s"),
        pl.col("trip_distance"),
        pickup.dt.date().alias("date"),
        (pickup.dt.weekday() - 1).cast(pl.Int8).alias("day_of_week"),
    )
    counts, daily, kept = pl.collect_all([counts_q, daily_q, kept_q])

    row = counts.row(0, named=True)
    funnel = {
        "steps": [{"name": name, "rows": int(row[name])} for name in STEPS],
        "rules": [{"name": name, "failed": int(row[f"rule:{name}"])} for name in rule_exprs],
        "month": f"{year}-{month:02d}",
        "borough": borough,
        "window": list(p.window),
        "weekdays": list(p.weekdays),
        "holiday_cutoff": p.holiday_cutoff,
    }
    empty = _empty_step_reason(funnel, lf, entering_clean, p, borough, lookup_label, year, month)
    if empty:
        raise EmptyStep(f"{trips_label}: {empty}", funnel)
    kept = kept.sort(["pickup", "PULocationID", "DOLocationID", "dropoff", "trip_distance"])
    daily = daily.with_columns(
        (pl.col("date").dt.weekday() - 1).cast(pl.Int8).alias("day_of_week"),
        (pl.col("date") < dt.date.fromisoformat(p.holiday_cutoff)).alias("before_holiday"),
    )
    return kept, funnel, daily


def _empty_step_reason(funnel: dict, window: pl.LazyFrame, entering_clean: pl.Expr, p: CleanParams,
                       borough: str, lookup_label: str, year: int, month: int) -> str | None:
    """Why the first step that left no rows did, naming its parameter; None if every step kept some."""
    steps = funnel["steps"]
    if steps[0]["rows"] == 0:
        return "the trips file has no rows"
    prev, step = next(((a, b) for a, b in itertools.pairwise(steps) if b["rows"] == 0), (None, None))
    if step is None:
        return None
    head = f"no rows left after step '{step['name']}' ({prev['rows']} rows entered it)"
    if step["name"] == "clean":
        return f"{head}: {_clean_reason(funnel, window, entering_clean, p, year, month)}"
    why = {
        "window": f"no pickup time of day in clean.window {list(p.window)} (start inclusive, end exclusive)",
        "manhattan": f"no trip with pickup and dropoff both in borough '{borough}' (param borough; zones of "
                     f"{lookup_label})",
        "before_holiday": f"no pickup before clean.holiday_cutoff {p.holiday_cutoff}",
        "weekdays": f"no pickup on clean.weekdays {list(p.weekdays)} (Monday = 0)",
    }[step["name"]]
    return f"{head}: {why}; check that the file is the month {year}-{month:02d} (data.year, data.month)"


def _clean_reason(funnel: dict, window: pl.LazyFrame, entering: pl.Expr, p: CleanParams, year: int,
                  month: int) -> str:
    """The rule(s) that removed the last rows entering ``clean``, with the values they expected and found."""
    specs = rule_specs(p, year, month)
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


def main(argv: list[str] | None = None) -> None:
    params = params_mod.load()
    manifest = read_json(paths.RAW_MANIFEST)
    outputs = (paths.CLEAN_TRIPS, paths.FUNNEL, paths.DAILY_COUNTS)
    prepare_outputs(*outputs)  # completes a killed run's replacement first: the funnel-only write must not mix
    try:
        kept, funnel, daily = run(
            params.clean, params.borough, paths.RAW_TRIPS, paths.RAW_LOOKUP,
            manifest["year"], manifest["month"],
            trips_label=origin_label(paths.RAW_TRIPS, manifest),
            lookup_label=origin_label(paths.RAW_LOOKUP, manifest),
        )
    except EmptyStep as exc:
        write_funnel_only(exc.funnel)
        raise UserError(f"{exc}; funnel written to {paths.FUNNEL}") from None
    with atomic_outputs(*outputs) as (t_trips, t_funnel, t_daily):
        kept.write_parquet(t_trips, compression="zstd", statistics=True)
        write_json(t_funnel, funnel)
        daily.write_csv(t_daily)
    for s in funnel["steps"]:
        print(f"{s['name']:>15}: {s['rows']:>10,}", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
