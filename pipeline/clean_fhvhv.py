"""The High Volume FHV cleaning rules (``clean.fhvhv``) and modelling set, for either layout.

Rules of the ``clean`` step, each a parameter (a null in a tested column fails its rule):

``trip_time``      ``trip_time`` (the 24-column layout; the 2019 layout: dropoff - pickup) in
                   ``clean.fhvhv.trip_time_s`` seconds, inclusive
``trip_miles``     ``trip_miles`` in ``clean.fhvhv.trip_miles``, inclusive; the 2019 layout has no miles,
                   so there the rule is not applied and the funnel lists it under ``not_applied``
``company``        ``hvfhs_license_num`` in ``clean.fhvhv.companies``
``shared_match``   with ``clean.fhvhv.exclude_shared_matched``: not a matched shared ride
                   (``shared_match_flag`` Y; the 2019 layout: ``SR_Flag`` 1, an empty flag a ride alone)
``access_a_ride``  with ``clean.fhvhv.exclude_access_a_ride``: ``access_a_ride_flag`` not Y; the 2019
                   layout has no such flag (not applied, listed under ``not_applied``)
``in_month``       the arrival time in the file's month

The steps around them are the yellow ones (window, borough, holiday cut-off, weekdays), on the arrival
time: the pickup, or with ``demand.arrival_time: request`` the request (24-column layout only; the
2019 layout has no request time, a one-line error). The modelling set's ``pickup`` is then the request
time; its trip time and places are the trip's own.
"""

from __future__ import annotations

from pathlib import Path

import polars as pl

from common.errors import UserError
from pipeline import waits
from pipeline.fhvhv import LAYOUT_24, LAYOUT_NAMES, SR_SHARED, YES, scan_fhvhv
from pipeline.rules import Reading, Rule, in_month, kept_columns
from pipeline.schema import FhvhvCleanParams

ARRIVAL = {"pickup": "pickup", "request": "request"}  # demand.arrival_time -> the canonical column
FILE_COLUMN = {"pickup": "pickup_datetime", "request": "request_datetime"}  # as messages name them


def rule_specs(p: FhvhvCleanParams, layout: str, year: int, month: int, month_param: str,
               arrival: str = "pickup") -> tuple[dict[str, Rule], list[dict]]:
    """The named rules of ``layout``, and those of the parameters that it cannot apply (with why)."""
    col = pl.col
    full = layout == LAYOUT_24
    trip_s = col("trip_time") if full else (col("dropoff") - col("pickup")).dt.total_seconds()
    trip_text = "trip_time" if full else "dropoff_datetime - pickup_datetime"
    specs = {
        "trip_time": Rule(trip_s.is_between(*p.trip_time_s, closed="both"), "clean.fhvhv.trip_time_s",
                          f"{trip_text} in {p.trip_time_s} s", trip_s),
    }
    skipped = []
    if full:
        specs["trip_miles"] = Rule(col("trip_miles").is_between(*p.trip_miles, closed="both"),
                                   "clean.fhvhv.trip_miles", f"trip_miles in {p.trip_miles} mi", col("trip_miles"))
    else:
        skipped.append({"name": "trip_miles", "param": "clean.fhvhv.trip_miles",
                        "why": f"{LAYOUT_NAMES[layout]} has no trip_miles"})
    specs["company"] = Rule(col("company").is_in(p.companies), "clean.fhvhv.companies",
                            f"hvfhs_license_num in {p.companies}", col("company"))
    if p.exclude_shared_matched:
        if full:
            specs["shared_match"] = Rule(col("shared_match_flag") != YES, "clean.fhvhv.exclude_shared_matched",
                                         f"shared_match_flag not {YES}", col("shared_match_flag"))
        else:  # an empty SR_Flag is a ride alone
            specs["shared_match"] = Rule(col("sr_flag").fill_null(0) != SR_SHARED,
                                         "clean.fhvhv.exclude_shared_matched", f"SR_Flag not {SR_SHARED}",
                                         col("sr_flag"))
    if p.exclude_access_a_ride:
        if full:
            specs["access_a_ride"] = Rule(col("access_a_ride_flag") != YES, "clean.fhvhv.exclude_access_a_ride",
                                          f"access_a_ride_flag not {YES}", col("access_a_ride_flag"))
        else:
            skipped.append({"name": "access_a_ride", "param": "clean.fhvhv.exclude_access_a_ride",
                            "why": f"{LAYOUT_NAMES[layout]} has no access_a_ride_flag"})
    specs["in_month"] = in_month(ARRIVAL[arrival], year, month, month_param, FILE_COLUMN[arrival])
    return specs, skipped


def reading(p: FhvhvCleanParams, path: str | Path, label: str, year: int, month: int, month_param: str,
            arrival_time: str) -> Reading:
    """One month's HVFHV file as clean reads it (:class:`pipeline.rules.Reading`)."""
    f = scan_fhvhv(path, label)
    if arrival_time == "request" and f.layout != LAYOUT_24:
        raise UserError(f"{label}: demand.arrival_time is 'request', but this file is in {LAYOUT_NAMES[f.layout]}, "
                        f"which has no request_datetime; expected {LAYOUT_NAMES[LAYOUT_24]} (or set "
                        "demand.arrival_time: pickup)")
    specs, skipped = rule_specs(p, f.layout, year, month, month_param, arrival_time)
    trip_s = specs["trip_time"].value
    distance = pl.col("trip_miles") if f.layout == LAYOUT_24 else pl.lit(None, dtype=pl.Float64)
    # the request clock counts the companies' own service level, the wait from request to on-scene
    wait = waits.wait_seconds() if arrival_time == "request" else None
    return Reading(f.frame, ARRIVAL[arrival_time], specs, kept_columns(ARRIVAL[arrival_time], "dropoff", trip_s,
                                                                       distance),
                   {"layout": f.layout, "not_applied": skipped}, wait)
