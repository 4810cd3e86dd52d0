"""Test episodes replayed from recorded trips (``eval.arrivals: replay``) instead of drawn from the Poisson model.

The demand stage keeps the trips the model was fitted from (``recorded_trips.parquet`` in the model
directory, :class:`common.contracts.demand_model.RecordedTrips`): every weekday window trip between two
different zones, with its day, its pickup second since the window start, origin, destination and
recorded trip time, and whether its day is held out (not among the first ``fit.holdout_fit_days``
weekdays the model is fitted on). On the sample city those trips are the sample city's synthetic
ones; on ``data.source`` tlc or local they are real.

A recorded day covers one window of W seconds (``window_s`` of model.json, 3600 s by default),
a test episode T = k W seconds (``sim.horizon_s``; the paper's 10 hours: k = 10). So an episode is
k recorded windows laid end to end: with the replayed days d_0 < d_1 < ... < d_{H-1} in date order,
episode e (e = 0 .. H - 1) is days d_e, d_{e+1}, ..., d_{e+k-1}, indices modulo H. There are as
many episodes as days, and every day fills every position of an episode once over them. The
passengers of the day in position j arrive at step j W + s, s their recorded second in the
window (TLC timestamps are whole seconds, the simulator's step), from their recorded origin to
their recorded destination, in the table's order (by second, then origin, destination and trip
time in LocationID order, which is the scenario's matrix order). With fewer days than windows
(H < k: the default month has 5 held-out days for 10 windows) a day recurs within an episode,
and ``info["days_repeat"]`` says so.

Time bins (a demand model with several bins). Its recorded window is the bins' whole span (the
trips' ``second`` counts from the first bin's start, as episode steps do), and an episode may not
outlast the span: episode e is then the one day d_e, its trips of the first ``horizon_s``
seconds (all of them when T is the span). One episode per replayed day, as above.

Every policy sees the same passengers on the same episode, as with the Poisson episodes. The
passengers have no patience (``Arrivals.patience`` None): the recorded trips say nothing of it.

With ``trip_times=True`` (``eval.replay_trip_time: recorded``) each passenger also carries its
recorded trip time (``Arrivals.trip_time``, instead of riding t_ij = d_ij / speed), and :mod:`sim.core` lets each ride its recorded duration; empty vehicles
still take t_ij. The default ``model`` serves every passenger in t_ij, as on the Poisson episodes,
so that the two rankings differ by the arrivals alone.
"""

from __future__ import annotations

import datetime as dt

import numpy as np

from common.contracts.demand_model import RecordedTrips
from common.errors import UserError
from common.io import metric
from sim.arrivals import Arrivals
from sim.scenario import Scenario


def windows_per_episode(horizon_s: int, window_s: int, binned: bool = False) -> int:
    """k = T / W, the recorded windows of one episode; T must be a whole number of windows.

    ``binned`` (a model with time bins): one window (a day of the bins), of which the episode
    replays the first T <= W seconds.
    """
    if binned:
        if not 0 < horizon_s <= window_s:
            raise UserError(f"sim.horizon_s = {horizon_s} is longer than the recorded window of {window_s} s "
                            "(model.json window_s, the span of the time bins): a replayed episode is one day")
        return 1
    if horizon_s <= 0 or horizon_s % window_s:
        raise UserError(f"sim.horizon_s = {horizon_s} is not a whole number of recorded windows of {window_s} s "
                        "(model.json window_s): eval.arrivals: replay lays whole windows end to end")
    return horizon_s // window_s


def episode_days(days: tuple[dt.date, ...], k: int) -> list[tuple[dt.date, ...]]:
    """Episode e: days e, e + 1, ..., e + k - 1 (modulo the number of days), one episode per day."""
    return [tuple(days[(e + j) % len(days)] for j in range(k)) for e in range(len(days))]


def _check(recorded: RecordedTrips | None, window_s: int | None) -> tuple[RecordedTrips, int]:
    if recorded is None:
        raise UserError("eval.arrivals is replay, but the demand model has no recorded_trips.parquet "
                        "(rerun the demand stage)")
    if window_s is not None and window_s != recorded.window_s:
        raise UserError(f"window_s {window_s} is not the recorded trips' window of {recorded.window_s} s")
    return recorded, recorded.window_s


def _replayed(recorded: RecordedTrips, held_out_only: bool) -> tuple[dt.date, ...]:
    days = recorded.days(held_out_only)
    if not days:
        what = "held-out day (every recorded weekday is among the fit.holdout_fit_days)" if held_out_only else "day"
        raise UserError(f"the demand model's recorded trips have no {what}: no episode to replay")
    return days


def _episode_rows(recorded: RecordedTrips, days: tuple[dt.date, ...],
                  horizon_s: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(row of each passenger, the window position of its day) of the episode made of ``days``.

    ``horizon_s`` shorter than one window (time bins) keeps the trips of its first seconds only.
    """
    slices = [recorded.rows_of(d) for d in days]
    rows = np.concatenate([np.arange(s.start, s.stop) for s in slices])
    position = np.repeat(np.arange(len(days)), [s.stop - s.start for s in slices])
    if horizon_s is not None and horizon_s < recorded.window_s:
        keep = recorded.second[rows] < horizon_s  # trips after the episode's end are not replayed
        rows, position = rows[keep], position[keep]
    return rows, position


def zone_index(scenario: Scenario, location_ids: np.ndarray, column: str) -> np.ndarray:
    """The scenario's matrix index of each LocationID (an error naming the first that is not a zone)."""
    ids = np.asarray(scenario.zone_ids, dtype=np.int64)
    order = np.argsort(ids, kind="stable")
    pos = np.searchsorted(ids[order], location_ids).clip(max=len(ids) - 1)
    found = ids[order][pos] == location_ids
    if not found.all():
        z = int(location_ids[np.argmax(~found)])
        raise UserError(f"recorded trips: {column} LocationID {z} is not a zone of the scenario {scenario.source}")
    return order[pos]


def replay_episodes(recorded: RecordedTrips | None, scenario: Scenario, horizon_s: int, window_s: int | None = None,
                    held_out_only: bool = True, trip_times: bool = False) -> tuple[list[Arrivals], dict]:
    """The test episodes of ``horizon_s`` steps replayed from ``recorded`` (see the module docstring).

    ``window_s`` defaults to the recorded window (model.json's ``window_s``); given, it must equal
    it. ``held_out_only=False`` replays every day of the split, fit days included. Returns the
    episodes (one per replayed day, in order) and ``info``: the days, the trips of each episode
    and whether days repeat within an episode. ``trip_times``: each passenger carries its recorded
    trip time (int64 seconds).
    """
    recorded, window_s = _check(recorded, window_s)
    k = windows_per_episode(horizon_s, window_s, scenario.n_bins > 1)
    days = _replayed(recorded, held_out_only)
    origin = zone_index(scenario, recorded.origin, "origin").astype(np.int32)
    dest = zone_index(scenario, recorded.dest, "dest").astype(np.int32)
    episodes, described = [], []
    for ep_days in episode_days(days, k):
        rows, position = _episode_rows(recorded, ep_days, horizon_s)
        time = (position * window_s + recorded.second[rows]).astype(np.int32)
        episodes.append(Arrivals(time=time, origin=origin[rows], dest=dest[rows],
                                 trip_time=recorded.trip_time_s[rows] if trip_times else None))
        described.append({"days": [d.isoformat() for d in ep_days], "trips": len(rows)})
    info = {
        "arrivals": "replay",
        "held_out_only": held_out_only,
        "days": [d.isoformat() for d in days],
        "trips_per_day": [recorded.rows_of(d).stop - recorded.rows_of(d).start for d in days],
        "window_s": window_s,
        "windows_per_episode": k,
        "horizon_s": horizon_s,
        "days_repeat": len(days) < k,
        "episodes": described,
        "trips": sum(e["trips"] for e in described),
    }
    return episodes, info


# ------------------------------------------------------------------ evaluation
REPLAY_PATIENCE_SEED = 20_191_216  # the patience stream of replayed episodes (their passengers are recorded)
RANKED_BY = ("avg_wait_min", "evmt_miles")


def evaluation_episodes(model_dir, scenario: Scenario, horizon_s: int, patience_s: float | None,
                        trip_time: str = "model") -> tuple[list, dict]:
    """The evaluation's replay episodes: the held-out days of ``model_dir``'s recorded trips, with an
    exponential patience of mean ``patience_s`` each when set (a fixed stream per episode), and with
    ``trip_time`` "recorded" (``eval.replay_trip_time``) each passenger's recorded trip time."""
    from common.contracts import demand_model
    from sim.arrivals import patience_rng, with_patience

    recorded = demand_model.read_recorded(model_dir)
    if recorded is None:
        raise UserError(f"eval.arrivals: replay, but {model_dir} has no recorded trips (rerun the demand stage)")
    arrivals, info = replay_episodes(recorded, scenario, horizon_s, trip_times=trip_time == "recorded")
    arrivals = [with_patience(a, patience_s, patience_rng(np.random.SeedSequence([REPLAY_PATIENCE_SEED, e])))
                for e, a in enumerate(arrivals)]
    info["trip_time"] = trip_time
    if trip_time == "recorded":
        model_tt = np.concatenate([scenario.tt[a.origin, a.dest] for a in arrivals]) if arrivals else np.zeros(0)
        ridden = np.concatenate([a.trip_time for a in arrivals]) if arrivals else np.zeros(0)
        # how the recorded durations compare with t_ij on the same passengers (the report shows it)
        info["trip_time_s"] = {"recorded_mean": metric(ridden.mean()) if ridden.size else None,
                               "model_mean": metric(model_tt.mean()) if model_tt.size else None}
    return arrivals, info


def rankings(poisson: dict, replayed: dict) -> dict:
    """Per metric, the policies ranked (best first) on the Poisson episodes and on the recorded ones,
    and Kendall's tau between the two orders (with its p-value; None for fewer than 3 policies)."""
    from scipy.stats import kendalltau

    out = {}
    names = [n for n in poisson if n in replayed]
    for key in RANKED_BY:
        a = [poisson[n][key] for n in names]
        b = [replayed[n][key] for n in names]
        entry = {"poisson": [n for _, n in sorted(zip(a, names))], "replay": [n for _, n in sorted(zip(b, names))],
                 "kendall_tau": None, "p_value": None}
        if len(names) >= 3:
            res = kendalltau(a, b)
            if np.isfinite(res.statistic):
                entry["kendall_tau"], entry["p_value"] = metric(res.statistic), metric(res.pvalue)
        out[key] = entry
    return out


def replay_block(fleets: dict, info: dict, data_source: str | None) -> dict:
    """``metrics.json["replay"]``: every policy on the recorded trips (``fleets``: their metric blocks), and
    where the trips came from (``data_source``: the sample city's are synthetic); the rankings beside the
    Poisson episodes' are added by the stage, which has those metrics."""
    return {
        "data_source": data_source,
        "synthetic": data_source == "sample",
        **{k: info[k] for k in ("days", "trips_per_day", "window_s", "windows_per_episode", "days_repeat", "trips",
                                "trip_time")},
        **({"trip_time_s": info["trip_time_s"]} if "trip_time_s" in info else {}),
        "episodes": len(info["episodes"]),
        "episode_days": [e["days"] for e in info["episodes"]],
        "fleets": fleets,
    }
