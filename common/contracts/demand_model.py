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
``model.json``               ``schema_version``, ``speed_mph``, ``bins`` and the writer's provenance

Time bins (schema version 2). ``model.json``'s ``bins`` lists the model's time-of-day bins,
contiguous ``[start, end)`` windows (``{"start": "08:00:00", "end": "09:00:00"}``); the rates
are constant within a bin and change between bins (a non-homogeneous Poisson process with
piecewise-constant rates). With one bin (the paper's 8-9 AM), ``arrival_rate_per_s.csv`` is its
rate and, as the paper assumes, it holds over any horizon. With several bins each also names its
own matrix, ``arrival_rate_per_s_bin<kk>.csv`` (kk = 00, 01, ...), and
``arrival_rate_per_s.csv`` holds their mean weighted by the bins' lengths (what a reader of one
matrix, e.g. the fluid bound over the day, wants). An episode then starts at the first bin's start
and spans at most the bins (:attr:`DemandModel.span_s`). A model built in memory without ``bins``
has one bin of unstated time.

:func:`write` writes all of them atomically (a failed write leaves the old
model); :func:`read` validates everything and raises a
:class:`~common.errors.UserError` that names the file. The mean interarrival
matrix is derived from the rates on writing, so the two cannot disagree.

Optional, and read on its own by :func:`read_recorded` (:func:`read` does not load it):

``recorded_trips.parquet``   the recorded trips the model was fitted from, one row per trip
                             between two different zones of the model (:class:`RecordedTrips`):
                             ``day`` (date), ``second`` (int, pickup time minus the window start,
                             in [0, window_s)), ``origin`` and ``dest`` (LocationID),
                             ``trip_time_s`` (int, dropoff minus pickup), ``held_out`` (bool: the
                             day is not a fit day); sorted by day, second, origin, dest, trip_time_s
``model.json`` ``recorded_trips``  its entry: ``file``, ``window_s``, ``fit_days`` and
                             ``held_out_days`` (ISO dates: every day of the table, a day without
                             trips included), and the trip counts

A model directory without the file (and the entry) is valid: :func:`read_recorded`
returns None. Optional files are versioned by their presence and their entry, not by
``schema_version``, so a model directory without them still reads.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.errors import UserError
from common.io import atomic_outputs, read_json, read_matrix_csv, write_json, write_matrix_csv

SCHEMA_VERSION = 2  # 2: time bins (``bins`` in model.json, one rate matrix per bin when several)

ZONES_FILE = "zones.csv"
RATE_FILE = "arrival_rate_per_s.csv"
INTERARRIVAL_FILE = "mean_interarrival_s.csv"
TRIP_TIME_FILE = "mean_trip_time_s.csv"
DISTANCE_FILE = "distance_miles.csv"
TRAVEL_TIME_FILE = "travel_time_s.csv"
MODEL_FILE = "model.json"
RECORDED_FILE = "recorded_trips.parquet"
RECORDED_KEY = "recorded_trips"  # its entry in model.json
BINS_KEY = "bins"  # its entry in model.json
DAY_S = 86_400


def bin_rate_file(k: int) -> str:
    """The rate matrix of bin ``k`` (written only when a model has several bins)."""
    return f"arrival_rate_per_s_bin{k:02d}.csv"


def clock(seconds: int) -> str:
    """Seconds after midnight as HH:MM:SS (24:00:00 for the end of the day)."""
    return f"{seconds // 3600:02d}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def parse_clock(text: object, where: str) -> int:
    """HH:MM or HH:MM:SS (00:00 to 24:00) as seconds after midnight."""
    parts = text.split(":") if isinstance(text, str) else []
    try:
        h, m, sec = (int(x) for x in (parts + ["0"])[:3]) if len(parts) in (2, 3) else (None,) * 3
    except ValueError:
        h = None
    if h is None or not (0 <= m < 60 and 0 <= sec < 60) or not 0 <= h * 3600 + m * 60 + sec <= DAY_S:
        raise UserError(f"{where}: expected a time of day HH:MM or HH:MM:SS (00:00 to 24:00), got {text!r}")
    return h * 3600 + m * 60 + sec


def validate_bins(bins: tuple[tuple[int, int], ...], where: str) -> None:
    """Bins are contiguous [start, end) windows of whole seconds within one day, in time order."""
    for k, (a, b) in enumerate(bins):
        if not (isinstance(a, (int, np.integer)) and isinstance(b, (int, np.integer)) and 0 <= a < b <= DAY_S):
            raise UserError(f"{where}: bin {k} [{a}, {b}) must be whole seconds with 0 <= start < end <= {DAY_S}")
        if k and bins[k - 1][1] != a:
            raise UserError(f"{where}: bin {k} starts at {clock(a)}, not where bin {k - 1} ends "
                            f"({clock(bins[k - 1][1])}); bins must be contiguous and in time order")


def mean_rate(bins: tuple[tuple[int, int], ...], bin_rates: np.ndarray) -> np.ndarray:
    """The bins' rates averaged with their lengths as weights (the day's mean lambda_ij)."""
    w = np.array([b - a for a, b in bins], dtype=np.float64)
    return np.tensordot(w / w.sum(), np.asarray(bin_rates, dtype=np.float64), axes=1)

#: Every file of a model directory, in writing order.
FILES = (RATE_FILE, INTERARRIVAL_FILE, TRIP_TIME_FILE, DISTANCE_FILE, TRAVEL_TIME_FILE, ZONES_FILE, MODEL_FILE)

ZONE_COLUMNS = ("LocationID", "name", "lat", "lon", "pickups")
RECORDED_COLUMNS = ("day", "second", "origin", "dest", "trip_time_s", "held_out")
RECORDED_SORT = RECORDED_COLUMNS[:5]  # the order of the rows

#: Longest travel time a model may hold (the simulator's arrival ring buffer is sized by it).
MAX_TRAVEL_TIME_S = 1 << 20

# Text formats. Rates are written to full float precision ("{:.17g}" reads back the same
# float), so lambda_ij = N_ij / exposure survives the file exactly, as the simulator draws from it.
RATE_FMT, INTERARRIVAL_FMT, TRIP_TIME_FMT, DISTANCE_FMT, TRAVEL_TIME_FMT = (
    "{:.17g}", "{:.6g}", "{:.1f}", "{:.4f}", "{:.0f}")


class TimeBins:
    """What piecewise-constant rates imply, for a class with ``bins`` and its rates under the names
    :attr:`RATE` (the mean, (n, n)) and :attr:`BIN_RATES` ((B, n, n) with B >= 2 bins, else None).

    Shared by :class:`DemandModel` and the simulator's ``Scenario``, which hold the same bins.
    """

    RATE, BIN_RATES = "rate", "bin_rates"

    @property
    def _bin_rates(self) -> np.ndarray | None:
        return getattr(self, self.BIN_RATES)

    @property
    def n_bins(self) -> int:
        return 1 if self._bin_rates is None else len(self.bins)

    @property
    def rates(self) -> np.ndarray:
        """(B, n, n): lambda_ij(b) per bin (one bin: the rate matrix as ``[None]``)."""
        return getattr(self, self.RATE)[None] if self._bin_rates is None else self._bin_rates

    @property
    def bin_offsets_s(self) -> np.ndarray:
        """(B,) int64: each bin's start in seconds after the first bin's start (the episode's step)."""
        if self._bin_rates is None:
            return np.zeros(1, dtype=np.int64)
        return np.array([a - self.bins[0][0] for a, _ in self.bins], dtype=np.int64)

    @property
    def span_s(self) -> int | None:
        """Seconds from the first bin's start to the last bin's end; None with one bin (any horizon)."""
        return None if self._bin_rates is None else int(self.bins[-1][1] - self.bins[0][0])


@dataclass(frozen=True, eq=False)
class DemandModel(TimeBins):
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
    recorded: RecordedTrips | None = None  # written when given; read back by read_recorded, not by read
    bins: tuple[tuple[int, int], ...] = ()  # [start, end) seconds after midnight; () = one bin of unstated time
    bin_rates: np.ndarray | None = None  # (B, n, n) lambda_ij(b), with B = len(bins) >= 2; None with one bin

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
        self._validate_bins(where)
        validate_travel_times(self.travel_time, where)
        validate_distances(self.distance, where)
        _check_speed(self.speed_mph, where)
        if self.recorded is not None:
            self.recorded.validate(f"{where}/{RECORDED_FILE}", self.zone_ids)
            if self.info.get("window_s", self.recorded.window_s) != self.recorded.window_s:
                raise UserError(f"{where}: the recorded trips' window_s {self.recorded.window_s} is not the "
                                f"model's {self.info['window_s']}")
        return self


    def _validate_bins(self, where: str) -> None:
        validate_bins(self.bins, where)
        if self.bin_rates is None:
            if len(self.bins) > 1:
                raise UserError(f"{where}: {len(self.bins)} bins but no rate matrix per bin (bin_rates)")
            return
        n, shape = self.n, np.shape(self.bin_rates)
        if len(self.bins) < 2 or shape != (len(self.bins), n, n):
            raise UserError(f"{where}: bin_rates has shape {shape}, expected ({len(self.bins)}, {n}, {n}) "
                            "for two or more bins (one bin: rate alone)")
        for k, lam in enumerate(self.bin_rates):
            validate_rates(lam, f"{where} (bin {k}, {clock(self.bins[k][0])}-{clock(self.bins[k][1])})",
                           allow_all_zero=True)
        if not np.allclose(self.rate, mean_rate(self.bins, self.bin_rates), rtol=1e-12, atol=0.0):
            raise UserError(f"{where}: rate must be the bins' length-weighted mean rate (common.contracts.demand_model.mean_rate)")


# ------------------------------------------------------------------- recorded trips
@dataclass(frozen=True, eq=False)
class RecordedTrips:
    """The recorded trips of a model (``recorded_trips.parquet``), in the file's row order.

    The rows are sorted by day, second, origin, dest and trip time, so the trips of one day are
    contiguous and in arrival order (:meth:`rows_of`). ``fit_days`` and ``held_out_days`` list
    every day of the split, a day without a trip included (it has no row).
    """

    day: np.ndarray  # (N,) datetime64[D]
    second: np.ndarray  # (N,) int64, pickup time minus the window start, in [0, window_s)
    origin: np.ndarray  # (N,) int64 LocationID
    dest: np.ndarray  # (N,) int64 LocationID, != origin
    trip_time_s: np.ndarray  # (N,) int64, the recorded trip time (dropoff minus pickup)
    held_out: np.ndarray  # (N,) bool: the row's day is one of held_out_days
    window_s: int  # the recorded window's length, seconds
    fit_days: tuple[dt.date, ...]  # in date order
    held_out_days: tuple[dt.date, ...]  # in date order

    @property
    def count(self) -> int:
        return len(self.second)

    def days(self, held_out_only: bool = True) -> tuple[dt.date, ...]:
        """The held-out days (or every day of the split), in date order."""
        return self.held_out_days if held_out_only else tuple(sorted(self.fit_days + self.held_out_days))

    def rows_of(self, day: dt.date) -> slice:
        """The rows of ``day`` (an empty slice for a day without trips)."""
        d = np.datetime64(day, "D")
        return slice(int(np.searchsorted(self.day, d, "left")), int(np.searchsorted(self.day, d, "right")))

    def summary(self) -> dict:
        """The ``recorded_trips`` entry of model.json."""
        return {
            "file": RECORDED_FILE, "window_s": int(self.window_s),
            "fit_days": [d.isoformat() for d in self.fit_days],
            "held_out_days": [d.isoformat() for d in self.held_out_days],
            "trips": self.count, "trips_fit": int((~self.held_out).sum()), "trips_held_out": int(self.held_out.sum()),
            "trips_per_held_out_day": [self.rows_of(d).stop - self.rows_of(d).start for d in self.held_out_days],
        }

    def validate(self, where: str, zone_ids: tuple[int, ...] | None = None) -> RecordedTrips:
        """Check the columns against each other, the days and ``zone_ids``; return self."""
        if not isinstance(self.window_s, (int, np.integer)) or isinstance(self.window_s, bool) or self.window_s < 1:
            raise UserError(f"{where}: window_s must be a whole number of seconds >= 1, got {self.window_s!r}")
        for name, days in (("fit_days", self.fit_days), ("held_out_days", self.held_out_days)):
            if list(days) != sorted(set(days)):
                raise UserError(f"{where}: {name} must be distinct dates in date order")
        if set(self.fit_days) & set(self.held_out_days):
            raise UserError(f"{where}: a day is both a fit day and a held-out day")
        cols = {c: getattr(self, c) for c in RECORDED_COLUMNS}
        for c, a in cols.items():
            kind = {"day": "M", "held_out": "b"}.get(c, "i")
            if np.ndim(a) != 1 or len(a) != self.count or a.dtype.kind != kind or (kind == "M" and a.dtype != "M8[D]"):
                raise UserError(f"{where}: column '{c}' must be one {RECORDED_DTYPES[c]} per trip")
        checks = (
            ("second", (self.second < 0) | (self.second >= self.window_s), f"outside [0, window_s = {self.window_s})"),
            ("dest", self.origin == self.dest, "equal to origin (an intrazonal trip)"),
            ("trip_time_s", self.trip_time_s < 0, "negative"),
            ("day", ~np.isin(self.day, np.array(self.fit_days + self.held_out_days, dtype="M8[D]")),
             "not among the fit and held-out days"),
            ("held_out", self.held_out != np.isin(self.day, np.array(self.held_out_days, dtype="M8[D]")),
             "not true exactly on the held-out days"),
        )
        if zone_ids is not None:
            ids = np.array(zone_ids)
            checks += (("origin", ~np.isin(self.origin, ids), f"not a zone of {ZONES_FILE}"),
                       ("dest", ~np.isin(self.dest, ids), f"not a zone of {ZONES_FILE}"))
        for c, bad, what in checks:
            if bad.any():
                k = int(np.argmax(bad))
                raise UserError(f"{where}: column '{c}' is {what} at row {k} ({cols[c][k]})")
        k = _first_unsorted([cols[c] for c in RECORDED_SORT])
        if k is not None:
            raise UserError(f"{where}: rows not sorted by {', '.join(RECORDED_SORT)} (row {k})")
        return self


RECORDED_DTYPES = {"day": "date", "second": "integer", "origin": "integer", "dest": "integer",
                   "trip_time_s": "integer", "held_out": "boolean"}
# How the table is written (polars, no timestamp in its metadata): the same rows give the same bytes.
PARQUET_SETTINGS = {"compression": "zstd", "compression_level": 3, "statistics": True, "row_group_size": 1 << 18}


def _first_unsorted(keys: list[np.ndarray]) -> int | None:
    """The first row k with row k - 1 after it in the lexicographic order of ``keys`` (primary first)."""
    if len(keys[0]) < 2:
        return None
    tied = np.ones(len(keys[0]) - 1, dtype=bool)
    bad = np.zeros_like(tied)
    for a in keys:
        bad |= tied & (a[:-1] > a[1:])
        tied &= a[:-1] == a[1:]
    return int(np.argmax(bad)) + 1 if bad.any() else None


# ------------------------------------------------------------------- checks
def validate_rates(lam: np.ndarray, where: str, allow_all_zero: bool = False) -> None:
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
    if lam.sum() <= 0 and not allow_all_zero:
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
    plan = [(model, Path(d), FILES + _bin_files(model) + ((RECORDED_FILE,) if model.recorded is not None else ()))
            for model, d in models]
    with atomic_outputs(*(d / name for _, d, names in plan for name in names)) as tmp:
        k = 0
        for model, _, names in plan:
            _write_files(model, dict(zip(names, tmp[k:k + len(names)])))
            k += len(names)
        for model, d, names in plan:  # no older model's table or bin matrices stay beside a new model
            # every bin file, 100 bins and more (3 digits) included
            stale = [p for p in d.glob(bin_rate_file(0).replace("00", "[0-9]*")) if p.name not in names]
            for path in stale + ([d / RECORDED_FILE] if model.recorded is None else []):
                path.unlink(missing_ok=True)
    return [d for _, d, _ in plan]


def _bin_files(model: DemandModel) -> tuple[str, ...]:
    return tuple(bin_rate_file(k) for k in range(len(model.bins))) if model.bin_rates is not None else ()


def _bins_entry(model: DemandModel) -> list[dict]:
    files = _bin_files(model)
    return [{"start": clock(a), "end": clock(b), **({"file": files[k]} if files else {})}
            for k, (a, b) in enumerate(model.bins)]


def write_recorded(path: str | Path, rec: RecordedTrips) -> None:
    """The table as parquet with :data:`PARQUET_SETTINGS` (validate ``rec`` first)."""
    import polars as pl  # here: the matrices' readers never pay for it

    pl.DataFrame([
        pl.Series("day", rec.day, dtype=pl.Date),
        *(pl.Series(c, getattr(rec, c), dtype=pl.Int32) for c in ("second", "origin", "dest", "trip_time_s")),
        pl.Series("held_out", rec.held_out, dtype=pl.Boolean),
    ]).write_parquet(path, **PARQUET_SETTINGS)


def _write_files(model: DemandModel, f: dict[str, Path]) -> None:
    ids = list(model.zone_ids)
    trip = model.mean_trip_time
    if trip is None:
        trip = np.full((model.n, model.n), np.nan)
    meta = {"schema_version": SCHEMA_VERSION, **model.info}
    meta["speed_mph"] = float(model.speed_mph)  # keeps its place when info already holds it
    meta[BINS_KEY] = _bins_entry(model)
    for k, name in enumerate(_bin_files(model)):
        write_matrix_csv(f[name], ids, model.bin_rates[k], RATE_FMT)
    if model.recorded is not None:
        meta[RECORDED_KEY] = model.recorded.summary()
        write_recorded(f[RECORDED_FILE], model.recorded)
    else:
        meta.pop(RECORDED_KEY, None)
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
    bins, bin_rates = _read_bins(d, meta, ids)
    return DemandModel(
        zone_ids=ids, names=names, lat=lat, lon=lon, pickups=pickups, rate=lam.astype(np.float64),
        distance=dist.astype(np.float64), travel_time=tt, speed_mph=speed, mean_trip_time=trip, info=meta,
        bins=bins, bin_rates=bin_rates,
    ).validate(str(d))


def _read_bins(d: Path, meta: dict, ids: tuple[int, ...]) -> tuple[tuple[tuple[int, int], ...], np.ndarray | None]:
    """model.json's ``bins`` and, with several, each bin's rate matrix."""
    where = f"{d / MODEL_FILE}: '{BINS_KEY}'"
    entry = meta.get(BINS_KEY)
    if not isinstance(entry, list) or not all(isinstance(b, dict) for b in entry):
        raise UserError(f"{where} must be a list of {{\"start\": ..., \"end\": ...}} objects, got {entry!r}")
    bins = tuple((parse_clock(b.get("start"), f"{where}[{k}].start"), parse_clock(b.get("end"), f"{where}[{k}].end"))
                 for k, b in enumerate(entry))
    validate_bins(bins, where)
    if len(bins) < 2:
        return bins, None
    rates = []
    for k, b in enumerate(entry):
        if b.get("file") != bin_rate_file(k):
            raise UserError(f"{where}[{k}].file must be {bin_rate_file(k)!r}, got {b.get('file')!r}")
        rates.append(_read_square(d / bin_rate_file(k), ids).astype(np.float64))
    return bins, np.stack(rates)


def _recorded_entry(entry: object, path: Path) -> tuple[int, tuple[dt.date, ...], tuple[dt.date, ...], int]:
    """(window_s, fit_days, held_out_days, trips) of model.json's ``recorded_trips`` entry."""
    where = f"{path}: '{RECORDED_KEY}'"
    if not isinstance(entry, dict):
        raise UserError(f"{where} must be a JSON object")
    window_s, trips = entry.get("window_s"), entry.get("trips")
    for key, value, least in (("window_s", window_s, 1), ("trips", trips, 0)):
        if not isinstance(value, int) or isinstance(value, bool) or value < least:
            raise UserError(f"{where}.{key} must be a whole number >= {least}, got {value!r}")
    days = []
    for key in ("fit_days", "held_out_days"):
        value = entry.get(key)
        try:
            days.append(tuple(dt.date.fromisoformat(d) for d in value))
        except (TypeError, ValueError):
            raise UserError(f"{where}.{key} must be a list of ISO dates, got {value!r}") from None
    return window_s, days[0], days[1], trips


def _read_recorded_table(path: Path) -> dict[str, np.ndarray]:
    import polars as pl

    try:
        df = pl.read_parquet(path)
    except Exception as exc:  # noqa: BLE001  (polars and pyarrow raise many kinds for a bad file)
        raise UserError(f"{path}: not a readable parquet file ({str(exc).splitlines()[0] if str(exc) else exc!r})") \
            from None
    missing = [c for c in RECORDED_COLUMNS if c not in df.columns]
    if missing:
        raise UserError(f"{path}: missing column(s) {', '.join(repr(c) for c in missing)} "
                        f"(expected {', '.join(RECORDED_COLUMNS)})")
    out = {}
    for c in RECORDED_COLUMNS:
        dtype = df.schema[c]
        want = RECORDED_DTYPES[c]
        if not {"date": dtype == pl.Date, "boolean": dtype == pl.Boolean}.get(want, dtype.is_integer()):
            raise UserError(f"{path}: column '{c}' is {dtype}, expected {want}")
        if df[c].null_count():
            raise UserError(f"{path}: column '{c}' has {df[c].null_count()} missing value(s)")
        a = df[c].to_numpy()
        out[c] = a.astype("M8[D]") if want == "date" else a.astype(bool if want == "boolean" else np.int64)
    return out


def read_recorded(model_dir: str | Path) -> RecordedTrips | None:
    """The recorded trips of a model directory, validated; None where it has none."""
    d = Path(model_dir)
    if not d.is_dir():
        raise UserError(f"{d}: demand model directory not found (run the demand stage first)")
    path, meta_path = d / RECORDED_FILE, d / MODEL_FILE
    meta = read_json(meta_path)
    entry = meta.get(RECORDED_KEY) if isinstance(meta, dict) else None
    if not path.exists():
        if entry is None:
            return None
        raise UserError(f"{path}: file not found, but {meta_path} lists it (rerun the demand stage)")
    if entry is None:
        raise UserError(f"{meta_path}: no '{RECORDED_KEY}' entry for {path} (rerun the demand stage)")
    window_s, fit_days, held_out_days, trips = _recorded_entry(entry, meta_path)
    rec = RecordedTrips(**_read_recorded_table(path), window_s=window_s, fit_days=fit_days,
                        held_out_days=held_out_days)
    if rec.count != trips:
        raise UserError(f"{path}: {rec.count} rows, but {meta_path} records {trips} trips (rerun the demand stage)")
    return rec.validate(str(path), _read_zones(d / ZONES_FILE)[0])
