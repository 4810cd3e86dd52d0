"""What the clean stage needs of one month's file of a service: its lazy frame, its arrival clock, its
named cleaning rules and the modelling set's columns. ``pipeline.clean`` makes the yellow one (the
paper's appendix), :mod:`pipeline.clean_fhvhv` the High Volume FHV one; the funnel's steps are the
same for both.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field

import polars as pl


@dataclass(frozen=True)
class Rule:
    """A cleaning rule: its test, and how an empty-step message names it."""

    test: pl.Expr      # true for a row that passes (null: a failure)
    param: str         # the parameter that sets it (or "the rule <name>" for a fixed one)
    expected: str      # what it admits, in the file's column names
    value: pl.Expr     # the value it tests, quoted as "found"


@dataclass(frozen=True)
class Reading:
    """One month's file as clean reads it."""

    frame: pl.LazyFrame
    arrival: str             # the column of a passenger's arrival time: the window, weekdays, cut-off, month
    specs: dict[str, Rule]   # the ``clean`` step's rules, by name
    kept: list[pl.Expr]      # the modelling set's columns (common.paths.CLEAN_COLUMNS), in order
    meta: dict = field(default_factory=dict)  # what the funnel says of the file beyond its counts
    wait: pl.Expr | None = None  # the wait to pickup (s) of a request (pipeline.waits), where clean counts it


def in_month(col: str, year: int, month: int, param: str, name: str | None = None) -> Rule:
    """The time in ``col`` lies in the file's month (TLC files carry a few stray rows of other months)."""
    t = pl.col(col)
    start, end = dt.datetime(year, month, 1), dt.datetime(year + month // 12, month % 12 + 1, 1)
    return Rule((t >= start) & (t < end), param, f"{name or col} in {year}-{month:02d}", t.dt.strftime("%Y-%m"))


def kept_columns(arrival: str, dropoff: str, trip_s: pl.Expr, distance: pl.Expr) -> list[pl.Expr]:
    """The modelling set's columns: ``pickup`` is the arrival time (and ``date``, ``day_of_week`` its day)."""
    t = pl.col(arrival)
    return [
        t.alias("pickup"),
        pl.col(dropoff).alias("dropoff"),
        pl.col("PULocationID").cast(pl.Int32),
        pl.col("DOLocationID").cast(pl.Int32),
        trip_s.cast(pl.Int32).alias("trip_time_s"),
        distance.alias("trip_distance"),
        t.dt.date().alias("date"),
        (t.dt.weekday() - 1).cast(pl.Int8).alias("day_of_week"),
    ]
