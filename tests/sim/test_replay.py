"""Replay of recorded trips: the contract's recorded_trips.parquet, and the episodes sim/replay.py makes of it.

* a known answer by hand: 2 zones, 3 held-out days of a 100 s window, episodes of 200 s;
* the contract round trip (write, read, dtypes, bytes, the held-out split of pipeline/holdout.py);
* bad files: a missing column, a wrong dtype, a file without its model.json entry: one-line errors;
* the demand stage rerun on the inputs of a default run (the workspace named by
  ``RIDEHAIL_DEFAULT_RUN``, skipped when unset) writes that run's model files byte for byte, and its
  recorded trips are the held-out days of ``results/fit/holdout.json``;
* a real month (../shared/data/real, skipped when absent): the data half, then replay episodes.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import os
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml

from common.contracts import demand_model
from common.contracts.demand_model import RecordedTrips
from common.errors import UserError
from pipeline.demand import recorded_trips
from pipeline.holdout import split_days
from sim.replay import replay_episodes
from sim.scenario import Scenario
from tests.helpers import REPO, requires_real

D = [dt.date(2019, 12, d) for d in (2, 3, 4, 5)]  # one fit day, three held-out days
# (day, second, origin, dest, trip_time_s), in the contract's order
ROWS = [
    (D[0], 5, 10, 20, 50),
    (D[1], 0, 10, 20, 30), (D[1], 7, 10, 20, 41), (D[1], 7, 20, 10, 40),
    (D[2], 99, 20, 10, 60),
    (D[3], 50, 20, 10, 70),
]


def recorded(rows=ROWS, fit=D[:1], held=D[1:], window_s=100) -> RecordedTrips:
    day, second, origin, dest, trip = (list(c) for c in zip(*rows)) if rows else ([],) * 5
    day = np.array(day, dtype="M8[D]")
    return RecordedTrips(
        day=day, second=np.array(second, np.int64), origin=np.array(origin, np.int64),
        dest=np.array(dest, np.int64), trip_time_s=np.array(trip, np.int64),
        held_out=np.isin(day, np.array(held, dtype="M8[D]")), window_s=window_s,
        fit_days=tuple(fit), held_out_days=tuple(held))


def scenario(ids=(10, 20)) -> Scenario:
    n = len(ids)
    off = 1 - np.eye(n)
    return Scenario(zone_ids=tuple(ids), names=tuple(f"z{z}" for z in ids), lam=off * 0.01,
                    tt=(off * 60).astype(np.int64), dist=off * 1.0, speed_mph=60.0, fleet=4)


def as_lists(a):
    return a.time.tolist(), a.origin.tolist(), a.dest.tolist()


# ------------------------------------------------------------------- the episodes, by hand
def test_known_answer_two_zones_three_held_out_days():
    eps, info = replay_episodes(recorded(), scenario(), horizon_s=200, window_s=100)
    # episode e: held-out days e, e + 1 (mod 3); the second window's passengers arrive 100 s later
    assert [as_lists(a) for a in eps] == [
        ([0, 7, 7, 199], [0, 0, 1, 1], [1, 1, 0, 0]),  # 3 Dec, 4 Dec
        ([99, 150], [1, 1], [0, 0]),  # 4 Dec, 5 Dec
        ([50, 100, 107, 107], [1, 0, 0, 1], [0, 1, 1, 0]),  # 5 Dec, 3 Dec
    ]
    assert all(a.time.dtype == a.origin.dtype == a.dest.dtype == np.int32 and a.patience is None for a in eps)
    assert [e["days"] for e in info["episodes"]] == [
        ["2019-12-03", "2019-12-04"], ["2019-12-04", "2019-12-05"], ["2019-12-05", "2019-12-03"]]
    assert [e["trips"] for e in info["episodes"]] == [4, 2, 4] and info["trips"] == 10
    assert info["days_repeat"] is False and info["windows_per_episode"] == 2 and info["trips_per_day"] == [3, 1, 1]
    own, _ = replay_episodes(recorded(), scenario(), horizon_s=200, window_s=100, trip_times=True)
    assert [a.trip_time.tolist() for a in own] == [[30, 41, 40, 60], [60, 70], [70, 30, 41, 40]]
    assert [as_lists(a) for a in own] == [as_lists(a) for a in eps]


def test_zone_order_is_the_scenarios_and_fit_days_join_on_request():
    eps, _ = replay_episodes(recorded(), scenario((20, 10)), 200)  # matrix order 20, 10
    assert as_lists(eps[0]) == ([0, 7, 7, 199], [1, 1, 0, 0], [0, 0, 1, 1])
    eps, info = replay_episodes(recorded(), scenario(), 200, held_out_only=False)
    assert info["days"] == [d.isoformat() for d in D] and len(eps) == 4
    assert as_lists(eps[0]) == ([5, 100, 107, 107], [0, 0, 0, 1], [1, 1, 1, 0])  # 2 Dec, then 3 Dec


def test_fewer_days_than_windows_repeat_and_say_so():
    eps, info = replay_episodes(recorded(), scenario(), 500)  # 5 windows of 3 days
    assert info["days_repeat"] is True
    assert info["episodes"][0]["days"] == ["2019-12-03", "2019-12-04", "2019-12-05", "2019-12-03", "2019-12-04"]
    assert eps[0].time.tolist() == [0, 7, 7, 199, 250, 300, 307, 307, 499]
    assert all((np.diff(a.time) >= 0).all() and a.time.max() < 500 for a in eps)
    # every day fills every position once over the episodes: each trip appears 5 times in all
    assert sum(a.count for a in eps) == 5 * 5


def test_a_held_out_day_without_trips_is_an_empty_window():
    rows = [r for r in ROWS if r[0] != D[2]]
    eps, info = replay_episodes(recorded(rows), scenario(), 200)
    assert info["trips_per_day"] == [3, 0, 1]
    assert as_lists(eps[1]) == ([150], [1], [0])  # 4 Dec (no trip), then 5 Dec


@pytest.mark.parametrize("kwargs, message", [
    ({"horizon_s": 150}, "sim.horizon_s = 150 is not a whole number of recorded windows of 100 s"),
    ({"horizon_s": 50}, "sim.horizon_s = 50"),
    ({"horizon_s": 200, "window_s": 3600}, "window_s 3600 is not the recorded trips' window of 100 s"),
])
def test_bad_horizons_are_one_line_errors(kwargs, message):
    with pytest.raises(UserError, match=message) as ei:
        replay_episodes(recorded(), scenario(), **kwargs)
    assert "\n" not in str(ei.value)


def test_a_missing_zone_no_held_out_day_or_no_table_are_errors():
    with pytest.raises(UserError, match="LocationID 20 is not a zone of the scenario"):
        replay_episodes(recorded(), scenario((10, 30)), 200)
    with pytest.raises(UserError, match="no held-out day"):
        replay_episodes(recorded(ROWS[:1], fit=D, held=()), scenario(), 200)
    with pytest.raises(UserError, match="no recorded_trips.parquet"):
        replay_episodes(None, scenario(), 200)


# ------------------------------------------------------------------- the contract
def model_with(rec: RecordedTrips | None):
    return dataclasses.replace(scenario().to_model(info={"window_s": 100}), recorded=rec)


def test_contract_round_trip_dtypes_and_bytes(tmp_path):
    rec = recorded()
    demand_model.write(model_with(rec), tmp_path / "a")
    demand_model.write(model_with(rec), tmp_path / "b")
    f = demand_model.RECORDED_FILE
    assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    schema = pl.read_parquet_schema(tmp_path / "a" / f)
    assert list(schema) == list(demand_model.RECORDED_COLUMNS)
    assert [schema[c] for c in schema] == [pl.Date, pl.Int32, pl.Int32, pl.Int32, pl.Int32, pl.Boolean]
    back = demand_model.read_recorded(tmp_path / "a")
    for c in demand_model.RECORDED_COLUMNS:
        assert np.array_equal(getattr(back, c), getattr(rec, c)), c
    assert back.day.dtype == "M8[D]" and back.second.dtype == np.int64 and back.held_out.dtype == bool
    assert (back.window_s, back.fit_days, back.held_out_days) == (100, tuple(D[:1]), tuple(D[1:]))
    meta = json.loads((tmp_path / "a" / demand_model.MODEL_FILE).read_text())
    assert meta["recorded_trips"]["trips_per_held_out_day"] == [3, 1, 1] and meta["recorded_trips"]["trips_fit"] == 1
    assert demand_model.read(tmp_path / "a").n == 2  # the matrices read as before
    # written again without recorded trips: no stale table, no entry, and read_recorded says None
    demand_model.write(model_with(None), tmp_path / "a")
    assert not (tmp_path / "a" / f).exists() and "recorded_trips" not in json.loads(
        (tmp_path / "a" / demand_model.MODEL_FILE).read_text())
    assert demand_model.read_recorded(tmp_path / "a") is None


def clean_trips(rows) -> pl.DataFrame:
    """Clean trips as the clean stage writes them: (date, "HH:MM:SS" pickup, origin, dest, trip time)."""
    return pl.DataFrame(
        [{"pickup": dt.datetime.combine(d, dt.time.fromisoformat(t)), "PULocationID": o, "DOLocationID": de,
          "trip_time_s": s, "date": d} for d, t, o, de, s in rows],
        schema={"pickup": pl.Datetime("us"), "PULocationID": pl.Int32, "DOLocationID": pl.Int32,
                "trip_time_s": pl.Int32, "date": pl.Date})


def test_the_demand_stage_table_and_the_holdout_split():
    days = [dt.date(2019, 12, d) for d in (2, 3, 4, 5, 6)]
    trips = clean_trips([
        (days[4], "08:59:59", 236, 48, 300), (days[0], "08:10:00", 48, 236, 200),
        (days[0], "08:00:01", 236, 48, 100), (days[0], "08:00:01", 236, 236, 90),  # intrazonal: dropped
        (days[1], "08:30:00", 236, 4, 500),  # zone 4 is not selected: dropped
        (days[3], "08:00:00", 48, 236, 80), (days[0], "08:00:01", 48, 236, 150),
    ])
    selection = {"zones": [236, 48], "days": [d.isoformat() for d in days], "window": ["08:00", "09:00"],
                 "window_s": 3600}
    rec = recorded_trips(trips, selection, fit_days=3)
    assert (rec.fit_days, rec.held_out_days) == tuple(tuple(x) for x in split_days(days, 3))
    assert rec.day.tolist() == [days[0]] * 3 + [days[3], days[4]]
    assert list(zip(rec.second.tolist(), rec.origin.tolist(), rec.dest.tolist(), rec.trip_time_s.tolist())) == [
        (1, 48, 236, 150), (1, 236, 48, 100), (600, 48, 236, 200), (0, 48, 236, 80), (3599, 236, 48, 300)]
    assert rec.held_out.tolist() == [False, False, False, True, True]
    rec.validate("here", (48, 236))


def test_the_demand_stage_table_has_six_columns_in_order(tmp_path):
    demand_model.write(model_with(recorded()), tmp_path / "m")
    df = pl.read_parquet(tmp_path / "m" / demand_model.RECORDED_FILE)
    assert df.columns == ["day", "second", "origin", "dest", "trip_time_s", "held_out"]
    assert df.height == len(ROWS) and df["held_out"].to_list() == [False] + [True] * 5


@pytest.mark.parametrize("change, column, message", [
    (lambda df: df.drop("trip_time_s"), "trip_time_s", "missing column(s) 'trip_time_s'"),
    (lambda df: df.with_columns(pl.col("second").cast(pl.Float64)), "second", "column 'second' is Float64"),
    (lambda df: df.with_columns(pl.col("day").cast(pl.String)), "day", "column 'day' is String, expected date"),
    (lambda df: df.with_columns(pl.col("held_out").cast(pl.Int8)), "held_out", "expected boolean"),
    (lambda df: df.with_columns(pl.lit(None, pl.Int32).alias("dest")), "dest", "column 'dest' has 6 missing"),
    (lambda df: df.with_columns(pl.col("second") + 100), "second", "column 'second' is outside [0, window_s = 100)"),
    (lambda df: df.reverse(), "", "rows not sorted by day, second, origin, dest, trip_time_s"),
    (lambda df: df.with_columns(pl.lit(30, pl.Int32).alias("origin")), "origin", "column 'origin' is not a zone"),
])
def test_a_bad_table_is_a_one_line_error_naming_the_file_and_column(tmp_path, change, column, message):
    demand_model.write(model_with(recorded()), tmp_path / "m")
    path = tmp_path / "m" / demand_model.RECORDED_FILE
    change(pl.read_parquet(path)).write_parquet(path)
    with pytest.raises(UserError) as ei:
        demand_model.read_recorded(tmp_path / "m")
    text = str(ei.value)
    assert "\n" not in text and text.startswith(str(path)) and message in text and column in text


def test_a_table_without_its_entry_or_an_entry_without_its_table(tmp_path):
    demand_model.write(model_with(recorded()), tmp_path / "m")
    meta_path = tmp_path / "m" / demand_model.MODEL_FILE
    meta = json.loads(meta_path.read_text())
    (tmp_path / "m" / demand_model.RECORDED_FILE).rename(tmp_path / "kept.parquet")
    with pytest.raises(UserError, match="recorded_trips.parquet: file not found, but .*model.json lists it"):
        demand_model.read_recorded(tmp_path / "m")
    (tmp_path / "kept.parquet").rename(tmp_path / "m" / demand_model.RECORDED_FILE)
    meta_path.write_text(json.dumps({k: v for k, v in meta.items() if k != "recorded_trips"}))
    with pytest.raises(UserError, match="model.json: no 'recorded_trips' entry"):
        demand_model.read_recorded(tmp_path / "m")
    meta_path.write_text(json.dumps({**meta, "recorded_trips": {**meta["recorded_trips"], "trips": 5}}))
    with pytest.raises(UserError, match="6 rows, but .* records 5 trips"):
        demand_model.read_recorded(tmp_path / "m")


# ------------------------------------------------------------------- the default sample city
#: A workspace where the default `dvc repro` ran (e.g. a fresh clone after `make repro`).
DEFAULT_RUN = Path(os.environ["RIDEHAIL_DEFAULT_RUN"]) if os.environ.get("RIDEHAIL_DEFAULT_RUN") else None
STAGE_INPUTS = ("data/raw/manifest.json", "data/clean/trips.parquet", "data/zones/zones.csv",
                "results/fit/selected_zones.json")


@pytest.mark.skipif(DEFAULT_RUN is None, reason="RIDEHAIL_DEFAULT_RUN (a workspace of the default run) not set")
def test_the_demand_stage_rerun_on_a_default_runs_inputs_writes_its_model_byte_for_byte(tmp_path, monkeypatch):
    from pipeline import demand

    run = DEFAULT_RUN
    missing = [f for f in (*STAGE_INPUTS, "data/model/model.json") if not (run / f).is_file()]
    assert not missing, f"RIDEHAIL_DEFAULT_RUN={run} lacks {missing}"
    for rel in STAGE_INPUTS:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(run / rel, tmp_path / rel)
    shutil.copy2(run / "params.yaml", tmp_path / "params.yaml")
    monkeypatch.chdir(tmp_path)
    demand.main()
    for sub in ("model", "model_alt"):
        names = sorted(f.name for f in (run / "data" / sub).iterdir())
        assert sorted(f.name for f in (tmp_path / "data" / sub).iterdir()) == names, sub
        for f in names:
            assert (tmp_path / "data" / sub / f).read_bytes() == (run / "data" / sub / f).read_bytes(), (sub, f)
    rec = demand_model.read_recorded(tmp_path / "data" / "model")
    model = json.loads((tmp_path / "data" / "model" / "model.json").read_text())
    holdout = json.loads((run / "results/fit/holdout.json").read_text())["overall"]
    assert [d.isoformat() for d in rec.held_out_days] == holdout["held_out_days"]
    assert [d.isoformat() for d in rec.fit_days] == holdout["fit_days"]
    assert rec.count == model["trips_between_zones"]
    eps, info = replay_episodes(rec, Scenario.from_model(demand_model.read(tmp_path / "data" / "model")), 36_000)
    assert len(eps) == len(rec.held_out_days) and info["days_repeat"] is (len(rec.held_out_days) < 10)
    assert sum(a.count for a in eps) == 10 * int(rec.held_out.sum())
    assert all((np.diff(a.time) >= 0).all() and 0 <= a.time.min() and a.time.max() < 36_000 for a in eps)


# ------------------------------------------------------------------- a real month
REAL_MONTH = 3  # March 2019: 21 weekdays, 10 fitted and 11 held out


@pytest.mark.slow
@pytest.mark.realdata
@requires_real
def test_a_real_month_gives_recorded_trips_and_replay_episodes(tmp_path):
    from tests.realdata import LOOKUP, ge_sample_parquet, shapefile_zip
    from tests.workspace import make_workspace, run

    root = make_workspace(tmp_path / "ws")
    raw = yaml.safe_load((root / "params.yaml").read_text())
    raw["data"].update(source="local", year=2019, month=REAL_MONTH, local={
        "trips": str(ge_sample_parquet(tmp_path / "trips.parquet", REAL_MONTH)),
        "zones": str(shapefile_zip(tmp_path / "zones.zip")), "lookup": str(LOOKUP)})
    (root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    for module in ("pipeline.download", "pipeline.zones", "pipeline.clean", "pipeline.fit", "pipeline.demand"):
        run(["python", "-m", module], cwd=root)
    model_dir = root / "data" / "model"
    rec = demand_model.read_recorded(model_dir)
    meta = json.loads((model_dir / "model.json").read_text())
    holdout = json.loads((root / "results/fit/holdout.json").read_text())["overall"]
    assert [d.isoformat() for d in rec.held_out_days] == holdout["held_out_days"] and len(rec.held_out_days) == 11
    assert 0 < rec.count == meta["trips_between_zones"] and rec.held_out.sum() > 0
    assert demand_model.read_recorded(root / "data" / "model_alt").count == rec.count
    eps, info = replay_episodes(rec, Scenario.from_model(demand_model.read(model_dir)), 36_000)
    assert len(eps) == 11 and info["days_repeat"] is False and info["trips"] == 10 * int(rec.held_out.sum())
    own, _ = replay_episodes(rec, Scenario.from_model(demand_model.read(model_dir)), 36_000, trip_times=True)
    assert [len(a.trip_time) for a in own] == [a.count for a in eps] and all((a.trip_time >= 60).all() for a in own)
