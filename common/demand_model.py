"""The demand-model directory: the one contract between the data pipeline and the simulator.

``pipeline`` (TLC trips -> model) writes it and ``sim`` (model -> policies ->
metrics) reads it; neither imports the other. This module is the only place
that knows its files, their formats and what makes them valid, so a writer and
a reader can never disagree.

A model of ``n`` zones, matrices in the order of ``zones.csv`` (row = origin i,
column = destination j):

``zones.csv``                LocationID, name, lat, lon, pickups (window pickups per zone)
``arrival_rate_per_s.csv``   lambda_ij, passengers per second (lambda_ii = 0, all >= 0)
``mean_interarrival_s.csv``  1 / lambda_ij, the paper's first matrix (``inf`` where lambda_ij = 0)
``mean_trip_time_s.csv``     mean observed trip time i -> j, the paper's second matrix (empty if none)
``distance_miles.csv``       d_ij, miles (d_ii = 0, all >= 0)
``travel_time_s.csv``        t_ij, whole seconds (t_ii = 0, >= 1 off the diagonal)
``model.json``               ``schema_version``, ``speed_mph`` and the writer's provenance

:func:`write` writes all of them atomically (a failed write leaves the old
model); :func:`read` validates everything and raises a
:class:`~common.errors.UserError` that names the file. The mean interarrival
matrix is derived from the rates on writing, so the two cannot disagree.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.errors import UserError
from common.io import atomic_outputs, read_json, read_matrix_csv, write_json, write_matrix_csv

SCHEMA_VERSION = 1

ZONES_FILE = "zones.csv"
RATE_FILE = "arrival_rate_per_s.csv"
INTERARRIVAL_FILE = "mean_interarrival_s.csv"
TRIP_TIME_FILE = "mean_trip_time_s.csv"
DISTANCE_FILE = "distance_miles.csv"
TRAVEL_TIME_FILE = "travel_time_s.csv"
MODEL_FILE = "model.json"

#: Every file of a model directory, in writing order.
FILES = (RATE_FILE, INTERARRIVAL_FILE, TRIP_TIME_FILE, DISTANCE_FILE, TRAVEL_TIME_FILE, ZONES_FILE, MODEL_FILE)

ZONE_COLUMNS = ("LocationID", "name", "lat", "lon", "pickups")

#: Longest travel time a model may hold (the simulator's arrival ring buffer is sized by it).
MAX_TRAVEL_TIME_S = 1 << 20

# Text formats. Rates are written to full float precision ("{:.17g}" reads back the same
# float), so lambda_ij = N_ij / exposure survives the file exactly, as the simulator draws from it.
RATE_FMT, INTERARRIVAL_FMT, TRIP_TIME_FMT, DISTANCE_FMT, TRAVEL_TIME_FMT = (
    "{:.17g}", "{:.6g}", "{:.1f}", "{:.4f}", "{:.0f}")


@dataclass(frozen=True, eq=False)
class DemandModel:
    """The contents of a model directory (see the module docstring for each field's meaning)."""

    zone_ids: tuple[int, ...]
    names: tuple[str, ...]
    lat: np.ndarray
    lon: np.ndarray
    pickups: np.ndarray  # (n,) int
    rate: np.ndarray  # (n, n) lambda_ij per second
    distance: np.ndarray  # (n, n) miles
    travel_time: np.ndarray  # (n, n) int64 seconds
    speed_mph: float
    mean_trip_time: np.ndarray | None = None  # (n, n) seconds, NaN where no trip was observed
    info: dict = field(default_factory=dict)  # provenance written into model.json

    @property
    def n(self) -> int:
        return len(self.zone_ids)

    def validate(self, where: str = "demand model") -> DemandModel:
        """Check shapes and values; return self (the reader's checks, for a model built in memory)."""
        n = self.n
        if n < 2:
            raise UserError(f"{where}: need at least 2 zones, found {n}")
        if len(set(self.zone_ids)) != n:
            raise UserError(f"{where}: duplicate LocationID")
        for name, arr in (("rate", self.rate), ("distance", self.distance), ("travel_time", self.travel_time)):
            if np.shape(arr) != (n, n):
                raise UserError(f"{where}: {name} has shape {np.shape(arr)}, expected {(n, n)}")
        validate_rates(self.rate, where)
        validate_travel_times(self.travel_time, where)
        validate_distances(self.distance, where)
        _check_speed(self.speed_mph, where)
        return self


# ------------------------------------------------------------------- checks
def validate_rates(lam: np.ndarray, where: str) -> None:
    if np.isnan(lam).any():
        i, j = np.argwhere(np.isnan(lam))[0]
        raise UserError(f"{where}: arrival rate is missing (NaN) at row {i}, column {j}")
    if not np.isfinite(lam).all():
        raise UserError(f"{where}: arrival rates must be finite")
    if (lam < 0).any():
        i, j = np.argwhere(lam < 0)[0]
        raise UserError(f"{where}: negative arrival rate {lam[i, j]} at row {i}, column {j}")
    if (np.diag(lam) != 0).any():
        raise UserError(f"{where}: lambda_ii must be 0 (no trips within a zone)")
    if lam.sum() <= 0:
        raise UserError(f"{where}: every arrival rate is 0")


def validate_travel_times(tt: np.ndarray, where: str) -> np.ndarray:
    """Check t_ij and return it as int64 whole seconds."""
    tt = np.asarray(tt)
    if not np.isfinite(tt).all():
        raise UserError(f"{where}: travel times must be finite numbers (found NaN or inf)")
    if (np.abs(tt - np.rint(tt)) > 1e-9).any():
        raise UserError(f"{where}: travel times must be whole seconds")
    tt = np.rint(tt).astype(np.int64)
    if (np.diag(tt) != 0).any():
        raise UserError(f"{where}: t_ii must be 0")
    off = ~np.eye(len(tt), dtype=bool)
    if (tt[off] < 1).any():
        i, j = np.argwhere((tt < 1) & off)[0]
        raise UserError(
            f"{where}: travel time {tt[i, j]} s at row {i}, column {j}; off the diagonal it must be >= 1 s")
    if tt.max() > MAX_TRAVEL_TIME_S:
        raise UserError(f"{where}: travel time {tt.max()} s exceeds the supported {MAX_TRAVEL_TIME_S} s")
    return tt


def validate_distances(dist: np.ndarray, where: str) -> None:
    if not np.isfinite(dist).all():
        raise UserError(f"{where}: distances must be finite numbers (found NaN or inf)")
    if (dist < 0).any():
        raise UserError(f"{where}: negative distance")
    if (np.diag(dist) != 0).any():
        raise UserError(f"{where}: d_ii must be 0")


def _check_speed(speed: object, where: str) -> float:
    if not isinstance(speed, (int, float)) or isinstance(speed, bool) or not speed > 0 or not math.isfinite(speed):
        raise UserError(f"{where}: expected a positive number 'speed_mph', got {speed!r}")
    return float(speed)


# ------------------------------------------------------------------- writing
def mean_interarrival(rate: np.ndarray) -> np.ndarray:
    """1 / lambda_ij, inf where lambda_ij = 0 (the diagonal included)."""
    with np.errstate(divide="ignore"):
        inter = np.where(rate > 0, 1.0 / np.where(rate > 0, rate, 1.0), np.inf)
    np.fill_diagonal(inter, np.inf)
    return inter


def _zones_text(model: DemandModel) -> str:
    lines = [",".join(ZONE_COLUMNS)]
    for k, z in enumerate(model.zone_ids):
        name = model.names[k]
        if any(c in name for c in ',"\n'):
            name = '"' + name.replace('"', '""') + '"'
        lines.append(f"{z},{name},{float(model.lat[k])!r},{float(model.lon[k])!r},{int(model.pickups[k])}")
    return "\n".join(lines) + "\n"


def write(model: DemandModel, out_dir: str | Path) -> Path:
    """Validate ``model`` and write it as a model directory, all files or none."""
    return write_all([(model, out_dir)])[0]


def write_all(models: list[tuple[DemandModel, str | Path]]) -> list[Path]:
    """Validate every model, then write them all as one unit (all directories or none)."""
    for model, out_dir in models:
        model.validate(str(out_dir))
    dirs = [Path(d) for _, d in models]
    with atomic_outputs(*(d / name for d in dirs for name in FILES)) as tmp:
        for k, (model, _) in enumerate(models):
            _write_files(model, dict(zip(FILES, tmp[k * len(FILES):(k + 1) * len(FILES)])))
    return dirs


def _write_files(model: DemandModel, f: dict[str, Path]) -> None:
    ids = list(model.zone_ids)
    trip = model.mean_trip_time
    if trip is None:
        trip = np.full((model.n, model.n), np.nan)
    meta = {"schema_version": SCHEMA_VERSION, **model.info}
    meta["speed_mph"] = float(model.speed_mph)  # keeps its place when info already holds it
    write_matrix_csv(f[RATE_FILE], ids, model.rate, RATE_FMT)
    write_matrix_csv(f[INTERARRIVAL_FILE], ids, mean_interarrival(model.rate), INTERARRIVAL_FMT)
    write_matrix_csv(f[TRIP_TIME_FILE], ids, trip, TRIP_TIME_FMT)
    write_matrix_csv(f[DISTANCE_FILE], ids, model.distance, DISTANCE_FMT)
    write_matrix_csv(f[TRAVEL_TIME_FILE], ids, model.travel_time, TRAVEL_TIME_FMT)
    f[ZONES_FILE].write_text(_zones_text(model))
    write_json(f[MODEL_FILE], meta)


# ------------------------------------------------------------------- reading
def _read_zones(path: Path) -> tuple[tuple[int, ...], tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        raise UserError(f"{path}: file not found (run the demand stage first)") from None
    header = list(rows[0].keys()) if rows else []
    missing = [c for c in ZONE_COLUMNS if c not in header]
    if missing:
        raise UserError(f"{path}: missing column(s) {', '.join(missing)} (expected {','.join(ZONE_COLUMNS)})")
    try:
        ids = tuple(int(r["LocationID"]) for r in rows)
        lat = np.array([float(r["lat"]) for r in rows])
        lon = np.array([float(r["lon"]) for r in rows])
        pickups = np.array([round(float(r["pickups"])) for r in rows], dtype=np.int64)
    except (TypeError, ValueError):
        raise UserError(f"{path}: LocationID and pickups must be integers and lat/lon numbers") from None
    if len(ids) < 2:
        raise UserError(f"{path}: need at least 2 zones, found {len(ids)}")
    if len(set(ids)) != len(ids):
        raise UserError(f"{path}: duplicate LocationID")
    return ids, tuple(r["name"] for r in rows), lat, lon, pickups


def _read_square(path: Path, zone_ids: tuple[int, ...]) -> np.ndarray:
    ids, m = read_matrix_csv(path)
    if tuple(ids) != zone_ids:
        raise UserError(
            f"{path}: zone IDs {ids} do not match {ZONES_FILE} ({list(zone_ids)}) in content or order")
    if m.shape != (len(zone_ids), len(zone_ids)):
        raise UserError(f"{path}: shape {m.shape}, expected {(len(zone_ids),) * 2}")
    return m


def read(model_dir: str | Path) -> DemandModel:
    """Read and validate a model directory; every problem is a UserError naming the file."""
    d = Path(model_dir)
    if not d.is_dir():
        raise UserError(f"{d}: demand model directory not found (run the demand stage first)")
    ids, names, lat, lon, pickups = _read_zones(d / ZONES_FILE)
    lam = _read_square(d / RATE_FILE, ids)
    validate_rates(lam, str(d / RATE_FILE))
    tt = validate_travel_times(_read_square(d / TRAVEL_TIME_FILE, ids), str(d / TRAVEL_TIME_FILE))
    dist = _read_square(d / DISTANCE_FILE, ids)
    validate_distances(dist, str(d / DISTANCE_FILE))
    path = d / MODEL_FILE
    meta = read_json(path)
    if not isinstance(meta, dict):
        raise UserError(f"{path}: expected a JSON object")
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise UserError(
            f"{path}: schema_version {version!r}, this code reads version {SCHEMA_VERSION} "
            "(rerun the demand stage)")
    speed = _check_speed(meta.get("speed_mph"), str(path))
    trip = _read_square(d / TRIP_TIME_FILE, ids)
    return DemandModel(
        zone_ids=ids, names=names, lat=lat, lon=lon, pickups=pickups, rate=lam.astype(np.float64),
        distance=dist.astype(np.float64), travel_time=tt, speed_mph=speed, mean_trip_time=trip, info=meta,
    )
