"""Stage ``demand``: the calibrated demand model of the selected zones.

Writes ``data/model/`` for the simulator through the contract in
:mod:`common.contracts.demand_model` (its one writer), matrices in the selected zones'
order of ascending LocationID (the order of the paper's distance table):

``arrival_rate_per_s.csv``   lambda_ij, passengers per second from i to j:
                             N_ij / (D * W), the Poisson MLE from N_ij weekday
                             window trips over D weekdays of W seconds each
``arrival_rate_per_s_bin<kk>.csv``  with several time bins (``demand.bins``, which fit
                             passes on in ``selected_zones.json``): lambda_ij(b) =
                             N_ij(b) / (D * W_b) from the trips with pickup in bin b of
                             W_b seconds; ``arrival_rate_per_s.csv`` is then their mean
                             weighted by the bins' lengths (the contract's ``mean_rate``)
``mean_interarrival_s.csv``  1 / lambda_ij, the paper's first matrix (``inf`` where
                             no trip was observed)
``mean_trip_time_s.csv``     mean observed trip time i -> j, the paper's second
                             matrix (empty where no trip was observed)
``distance_miles.csv``       d_ij in miles between zone centroids: by default
                             (``model.distance: paper``) the paper's computation,
                             a haversine with latitude and longitude swapped, which
                             reproduces its distance table; ``haversine`` is the
                             correct great-circle distance
``travel_time_s.csv``        t_ij in whole seconds: d_ij at ``model.speed_mph``
                             (default, as the paper) or the observed mean trip time
                             (``model.travel_time: observed``; pairs never observed
                             fall back to distance / speed and are counted)
``zones.csv``                LocationID, name, lat, lon, pickups

and ``data/model_alt/``, the same demand on the other distance reading
(``haversine`` when ``model.distance`` is ``paper``, and the other way round),
so that the evaluation can show what the paper's swapped distances change.
``model.json``               provenance: source, month, the service and arrival clock of the trips
                             (``service``, ``arrival_time``, ``layouts``: High Volume FHV only, see
                             :mod:`common.contracts.modelling_set`), window (the bins' span), days, units,
                             counts, the handling of empty pairs and input checksums; the
                             bins (the contract's ``bins``) and, with several, each bin's
                             trips and expected arrivals
``recorded_trips.parquet``   the trips themselves, for replaying recorded days
                             (``eval.arrivals: replay``, :mod:`sim.replay`): every clean
                             weekday window trip between two different selected zones, its
                             day, its pickup second since the window start, origin, destination,
                             recorded trip time and whether its day is held out (the split of
                             :mod:`pipeline.holdout`: the first ``fit.holdout_fit_days`` weekdays
                             are fitted, the rest held out); ``model.json`` gets its entry
                             ``recorded_trips`` (the days of the split and the trip counts).
                             Nothing else changes with it. On the sample city these trips are
                             synthetic (the sample city's), on ``data.source`` tlc or local real.

OD pairs with no observed trip get lambda_ij = 0: a pair never seen in D weekday
windows has a rate too small to matter, and inventing one would be a guess.
Intrazonal trips (i == j) are counted in ``model.json`` but lambda_ii = 0, as in
the paper's model. Travel times off the diagonal are at least one second.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import sys

import numpy as np
import polars as pl

from common import paths
from common.contracts import demand_model, modelling_set
from common.contracts.demand_model import DemandModel, RecordedTrips
from common.errors import UserError, run_main
from common.io import read_json, read_json_keys, read_table, sha256_file
from pipeline.fit import window_times
from pipeline.geo import distance_matrix_miles, paper_distance_miles
from pipeline.holdout import split_days
from common.params import load
from pipeline.schema import DemandView, ModelParams, clock_seconds

EPISODE_S = 36_000  # the paper's 10-hour test episode (Section 5.2), for the expected-arrivals figure


def od_matrices(trips: pl.DataFrame, ids: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Trip counts N_ij and mean trip times (NaN where N_ij = 0) among ``ids``."""
    index = {z: k for k, z in enumerate(ids)}
    od = (
        trips.filter(pl.col("PULocationID").is_in(ids) & pl.col("DOLocationID").is_in(ids))
        .group_by("PULocationID", "DOLocationID")
        .agg(pl.len().alias("n"), pl.col("trip_time_s").mean().alias("mean_s"))
    )
    n = len(ids)
    counts = np.zeros((n, n))
    mean_s = np.full((n, n), np.nan)
    for o, d, c, m in od.iter_rows():
        counts[index[o], index[d]] = c
        mean_s[index[o], index[d]] = m
    return counts, mean_s


def distances(lat: np.ndarray, lon: np.ndarray, kind: str) -> np.ndarray:
    if kind == "paper":
        return paper_distance_miles(lat, lon)
    return distance_matrix_miles(lat, lon)


def travel_times(d: np.ndarray, mean_trip_s: np.ndarray, p: ModelParams) -> tuple[np.ndarray, int]:
    """t_ij in whole seconds, and how many off-diagonal pairs fell back to distance / speed."""
    by_speed = d / p.speed_mph * 3600.0
    t = by_speed
    fallback = 0
    if p.travel_time == "observed":
        missing = np.isnan(mean_trip_s)
        np.fill_diagonal(missing, False)
        fallback = int(missing.sum())
        t = np.where(np.isnan(mean_trip_s), by_speed, mean_trip_s)
    t = np.rint(t).astype(np.int64)
    off = ~np.eye(len(d), dtype=bool)
    t[off] = np.maximum(t[off], 1)
    np.fill_diagonal(t, 0)
    return t, fallback


OTHER_DISTANCE = {"paper": "haversine", "haversine": "paper"}


def other_network(model: DemandModel, p: ModelParams) -> DemandModel:
    """The same demand on the other distance reading (``data/model_alt``): what the swap changes."""
    q = p.model_copy(update={"distance": OTHER_DISTANCE[p.distance]})
    d = distances(model.lat, model.lon, q.distance)
    np.fill_diagonal(d, 0.0)
    t, fallback = travel_times(d, model.mean_trip_time, q)
    info = {**model.info, "distance": q.distance, "distance_note": DISTANCE_NOTES[q.distance],
            "travel_time_fallback_pairs": fallback, "max_travel_time_s": int(t.max()),
            "alternative_of": str(paths.MODEL_DIR)}
    return dataclasses.replace(model, distance=d, travel_time=t, info=info)


DISTANCE_NOTES = {
    "paper": "the paper's computation: haversine with latitude and longitude swapped (its distance table)",
    "haversine": "great-circle miles between zone centroids",
}


def selection_bins(selection: dict) -> tuple[tuple[int, int], ...]:
    """The time bins of fit's selection (``bins`` with several, else its one ``window``), in seconds."""
    bins = selection.get("bins") or [selection["window"]]
    return tuple((clock_seconds(a), clock_seconds(b)) for a, b in bins)


def bin_of(trips: pl.DataFrame, bins: tuple[tuple[int, int], ...]) -> np.ndarray:
    """Each trip's bin (index into ``bins``) by its pickup time of day; a trip outside every bin is an error."""
    p = pl.col("pickup")
    tod = p.dt.hour().cast(pl.Int32) * 3600 + p.dt.minute().cast(pl.Int32) * 60 + p.dt.second().cast(pl.Int32)
    t = trips.select(tod.alias("t"))["t"].to_numpy()
    k = np.searchsorted(np.array([a for a, _ in bins]), t, side="right") - 1
    outside = (k < 0) | (t >= bins[-1][1])
    if outside.any():
        span = f"{demand_model.clock(bins[0][0])}-{demand_model.clock(bins[-1][1])}"
        raise UserError(f"{paths.CLEAN_TRIPS}: {int(outside.sum())} trips outside the bins' span {span} "
                        "(rerun clean and fit)")
    return k


def bin_counts(trips: pl.DataFrame, ids: list[int], bins: tuple[tuple[int, int], ...]) -> np.ndarray:
    """(B, n, n) N_ij(b): the trips between two different zones of ``ids`` with pickup in bin b."""
    k = bin_of(trips, bins)
    out = np.zeros((len(bins), len(ids), len(ids)))
    for b in range(len(bins)):
        out[b], _ = od_matrices(trips.filter(pl.Series(k == b)), ids)
        np.fill_diagonal(out[b], 0)
    return out


def bins_info(counts: np.ndarray, rates: np.ndarray, bins: tuple[tuple[int, int], ...]) -> dict:
    """model.json's figures per bin (several bins only): trips between zones and expected arrivals."""
    widths = np.array([b - a for a, b in bins], dtype=np.float64)
    arrivals = rates.sum(axis=(1, 2)) * widths
    return {
        "trips_per_bin": [int(x) for x in counts.sum(axis=(1, 2))],
        "expected_arrivals_per_bin": [round(float(x), 1) for x in arrivals],
        "expected_arrivals_per_span": round(float(arrivals.sum()), 1),
    }


def build(trips: pl.DataFrame, zones: pl.DataFrame, selection: dict, p: ModelParams) -> DemandModel:
    ids = sorted(selection["zones"])
    table = zones.filter(pl.col("LocationID").is_in(ids)).sort("LocationID")
    if table.height != len(ids):
        missing = sorted(set(ids) - set(table["LocationID"].to_list()))
        raise UserError(f"{paths.ZONES_TABLE}: selected zones {missing} are missing")
    days = selection["days"]
    window_s = selection["window_s"]
    exposure_s = len(days) * window_s
    bins = selection_bins(selection)
    counts, mean_trip = od_matrices(trips, ids)
    intrazonal = int(np.trace(counts))
    np.fill_diagonal(counts, 0)
    if len(bins) == 1:  # N_ij / (D W), as the paper: one division, not a mean over one bin
        bin_of(trips, bins)  # every trip in the window
        by_bin, per_bin, rate = None, None, counts / exposure_s
    else:  # N_ij(b) / (D W_b); the one matrix is the contract's length-weighted mean of the bins'
        by_bin = bin_counts(trips, ids, bins)
        per_bin = by_bin / (len(days) * np.array([b - a for a, b in bins], dtype=np.float64))[:, None, None]
        rate = demand_model.mean_rate(bins, per_bin)
    lat, lon = table["lat"].to_numpy(), table["lon"].to_numpy()
    d = distances(lat, lon, p.distance)
    np.fill_diagonal(d, 0.0)
    t, fallback = travel_times(d, mean_trip, p)
    pickups = dict(zip(selection["zones"], selection["pickups"]))
    off = ~np.eye(len(ids), dtype=bool)
    info = {
        "zones": ids,
        "days": days,
        "window": selection["window"],
        "window_s": window_s,
        "exposure_s": exposure_s,
        "trips_between_zones": int(counts.sum()),
        "intrazonal_trips_dropped": intrazonal,
        "od_pairs": int(off.sum()),
        "od_pairs_without_trips": int((counts[off] == 0).sum()),
        "empty_pairs": "lambda_ij = 0, mean interarrival inf, mean trip time empty",
        "expected_arrivals_per_10h": round(float(rate.sum() * EPISODE_S), 1),
        **(bins_info(by_bin, per_bin, bins) if per_bin is not None else {}),
        "speed_mph": p.speed_mph,
        "distance": p.distance,
        "distance_note": DISTANCE_NOTES[p.distance],
        "travel_time": p.travel_time,
        "travel_time_fallback_pairs": fallback,
        "max_travel_time_s": int(t.max()),
        "units": {
            "arrival_rate_per_s": "passengers per second", "mean_interarrival_s": "seconds",
            "mean_trip_time_s": "seconds", "distance_miles": "miles", "travel_time_s": "whole seconds",
        },
    }
    return DemandModel(
        zone_ids=tuple(ids), names=tuple(table["zone"].to_list()), lat=lat, lon=lon,
        pickups=np.array([pickups[z] for z in ids], dtype=np.int64), rate=rate, distance=d, travel_time=t,
        speed_mph=p.speed_mph, mean_trip_time=mean_trip, info=info, bins=bins, bin_rates=per_bin,
    )


def recorded_trips(trips: pl.DataFrame, selection: dict, fit_days: int) -> RecordedTrips:
    """The trips between two different selected zones as recorded, each day fit or held out."""
    ids = sorted(selection["zones"])
    days = [dt.date.fromisoformat(d) for d in selection["days"]]
    fit, held = split_days(days, fit_days)
    pu, do = pl.col("PULocationID"), pl.col("DOLocationID")
    table = (
        window_times(trips.filter(pu.is_in(ids) & do.is_in(ids) & (pu != do)), selection["window"])
        .select(pl.col("date").alias("day"), pl.col("t_s").alias("second"), pu.alias("origin"), do.alias("dest"),
                pl.col("trip_time_s"))
        .sort(*demand_model.RECORDED_SORT)
    )
    cols = {c: table[c].to_numpy().astype(np.int64) for c in ("second", "origin", "dest", "trip_time_s")}
    day = table["day"].to_numpy().astype("M8[D]")
    return RecordedTrips(day=day, **cols, held_out=np.isin(day, np.array(held, dtype="M8[D]")),
                         window_s=int(selection["window_s"]), fit_days=tuple(fit), held_out_days=tuple(held))


def main() -> None:
    params = load(DemandView)
    manifest = read_json(paths.RAW_MANIFEST)
    selection = read_json_keys(paths.FIT_SELECTED, ("zones", "pickups", "days", "window", "window_s"))
    trips_are = modelling_set.of(read_json(paths.FUNNEL), paths.FUNNEL)
    trips = read_table(paths.CLEAN_TRIPS, paths.DEMAND_TRIP_COLUMNS)
    zones = read_table(paths.ZONES_TABLE, paths.DEMAND_ZONE_COLUMNS)
    model = build(trips, zones, selection, params.model)
    provenance = {
        "source": manifest.get("source"),
        "month": f"{manifest['year']}-{manifest['month']:02d}",
        # several months (data.months): all of them; absent for one month, which "month" names
        **({"months": list(manifest["months"])} if manifest.get("months") else {}),
        # the service and arrival clock of the trips (HVFHV only; none for the paper's yellow pickups)
        **modelling_set.fields(trips_are),
        "inputs": {
            str(paths.CLEAN_TRIPS): sha256_file(paths.CLEAN_TRIPS),
            str(paths.ZONES_TABLE): sha256_file(paths.ZONES_TABLE),
            str(paths.FIT_SELECTED): sha256_file(paths.FIT_SELECTED),
            "raw": {f["name"]: f["sha256"] for f in manifest.get("files", [])},
        },
    }
    recorded = recorded_trips(trips, selection, params.fit.holdout_fit_days)
    model = dataclasses.replace(model, info={**provenance, **model.info}, recorded=recorded)
    # Both readings of the network as one unit: never a new model beside a stale other reading.
    demand_model.write_all([(model, paths.MODEL_DIR), (other_network(model, params.model), paths.MODEL_ALT_DIR)])
    print(summary(model, recorded), file=sys.stderr)


def summary(model: DemandModel, recorded: RecordedTrips) -> str:
    """What the stage prints: trips, expected arrivals (per bin when several), the held-out trips."""
    info = model.info
    arrivals = f"{info['expected_arrivals_per_10h']:,} expected arrivals per 10 h"
    if model.n_bins > 1:
        per_bin = ", ".join(f"{demand_model.clock(a)[:5]} {x:,}" for (a, _), x in
                            zip(model.bins, info["expected_arrivals_per_bin"]))
        arrivals = (f"{info['expected_arrivals_per_span']:,} expected arrivals over the {model.n_bins} bins "
                    f"({per_bin})")
    return (f"{model.n} zones, {info['trips_between_zones']:,} trips over {len(info['days'])} days: {arrivals}; "
            f"recorded: {int(recorded.held_out.sum()):,} trips on {len(recorded.held_out_days)} held-out days")


if __name__ == "__main__":
    run_main(main)
