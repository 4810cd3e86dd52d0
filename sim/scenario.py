"""The network the simulator runs on: zones, demand, travel times and distances.

A :class:`Scenario` is the paper's Section 3 data for one run: ``n`` zones (the
stations), the Poisson arrival rates ``lam[i, j]`` = lambda_ij (passengers per
second from i to j, lambda_ii = 0), the deterministic travel times
``tt[i, j]`` = t_ij (whole seconds, 0 on the diagonal, >= 1 elsewhere), the
distances ``dist[i, j]`` = d_ij (miles), the speed used to turn one into the
other, and the fleet size ``fleet`` = m.

:func:`load_model_dir` reads the demand model that the ``demand`` stage writes
to ``data/model/`` and validates it; every inconsistency is a
:class:`~pipeline.errors.PipelineError` that names the file.
:func:`paper_like_scenario` builds the 20-zone Midtown network of the paper
from the tables in ``pipeline/paperdata`` (used by the tests, the benchmark and
whenever no demand model is at hand); :func:`write_model_dir` writes any
scenario in the demand stage's format, so loader tests can round-trip it.

The fleet starts evenly spread: every zone gets ``m // n`` idle vehicles and
the ``m % n`` remaining ones go, one each, to the first zones in matrix order
(the row order of ``zones.csv``); see :meth:`Scenario.initial_vehicles`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError
from pipeline.io import read_json, read_matrix_csv, write_json, write_matrix_csv

PAPERDATA = Path(__file__).resolve().parents[1] / "pipeline" / "paperdata"

ZONES_FILE = "zones.csv"
RATE_FILE = "arrival_rate_per_s.csv"
INTERARRIVAL_FILE = "mean_interarrival_s.csv"
TRIP_TIME_FILE = "mean_trip_time_s.csv"
DISTANCE_FILE = "distance_miles.csv"
TRAVEL_TIME_FILE = "travel_time_s.csv"
MODEL_FILE = "model.json"

#: Files of a model directory that the simulator reads (the evaluate stage's deps).
SCENARIO_FILES = (ZONES_FILE, RATE_FILE, DISTANCE_FILE, TRAVEL_TIME_FILE, MODEL_FILE)

#: Longest travel time the core accepts (its arrival ring buffer is sized by it).
MAX_TRAVEL_TIME_S = 1 << 20

#: The paper's test episode has 46,377 arrivals (seed 0); this is the expectation used
#: for the paper-like demand, i.e. the 10-hour mean of the sample city's 20-zone model.
PAPER_EXPECTED_ARRIVALS = 46_472
PAPER_HORIZON_S = 36_000


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated network (see the module docstring for the notation)."""

    zone_ids: tuple[int, ...]
    names: tuple[str, ...]
    lam: np.ndarray  # (n, n) float64, lambda_ij per second
    tt: np.ndarray  # (n, n) int64, t_ij seconds
    dist: np.ndarray  # (n, n) float64, d_ij miles
    speed_mph: float
    fleet: int = 1000
    source: str = "paper-like"
    lat: np.ndarray | None = field(default=None, repr=False)
    lon: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for name in ("lam", "tt", "dist"):
            arr = getattr(self, name)
            arr.setflags(write=False)
        if self.fleet < 0:
            raise PipelineError(f"fleet size must be >= 0, got {self.fleet}")

    @property
    def n(self) -> int:
        return len(self.zone_ids)

    @property
    def total_rate(self) -> float:
        """Sum of lambda_ij: passengers per second over the whole network."""
        return float(self.lam.sum())

    @property
    def max_travel_time(self) -> int:
        """t_max, the longest travel time in seconds."""
        return int(self.tt.max())

    def expected_arrivals(self, horizon_s: int) -> float:
        return self.total_rate * horizon_s

    def with_fleet(self, fleet: int) -> Scenario:
        return replace(self, fleet=int(fleet))

    def initial_vehicles(self) -> np.ndarray:
        """Idle vehicles per zone at t = 0: m // n each, the remainder to the first zones."""
        base, rem = divmod(self.fleet, self.n)
        v0 = np.full(self.n, base, dtype=np.int64)
        v0[:rem] += 1
        return v0

    def neighbors(self, k: int) -> np.ndarray:
        """Neighbor(i): the k zones nearest to i by travel time, nearest first.

        Row i of the (n, k) result excludes i itself. Ties in t_ij are broken by
        d_ij, then by matrix order, so the result is deterministic.
        """
        n = self.n
        if not 1 <= k <= n - 1:
            raise PipelineError(f"sim.neighbors must be between 1 and n - 1 = {n - 1}, got {k}")
        out = np.empty((n, k), dtype=np.int64)
        idx = np.arange(n)
        for i in range(n):
            others = idx[idx != i]
            order = np.lexsort((others, self.dist[i, others], self.tt[i, others]))
            out[i] = others[order[:k]]
        return out


# ------------------------------------------------------------------- validation
def _check_square(path: Path, ids: list[int], zone_ids: tuple[int, ...], m: np.ndarray) -> None:
    if tuple(ids) != zone_ids:
        raise PipelineError(
            f"{path}: zone IDs {ids} do not match {ZONES_FILE} ({list(zone_ids)}) in content or order"
        )
    if m.shape != (len(zone_ids), len(zone_ids)):
        raise PipelineError(f"{path}: shape {m.shape}, expected {(len(zone_ids),) * 2}")


def validate_rates(lam: np.ndarray, where: str) -> None:
    if np.isnan(lam).any():
        i, j = np.argwhere(np.isnan(lam))[0]
        raise PipelineError(f"{where}: arrival rate is missing (NaN) at row {i}, column {j}")
    if not np.isfinite(lam).all():
        raise PipelineError(f"{where}: arrival rates must be finite")
    if (lam < 0).any():
        i, j = np.argwhere(lam < 0)[0]
        raise PipelineError(f"{where}: negative arrival rate {lam[i, j]} at row {i}, column {j}")
    if (np.diag(lam) != 0).any():
        raise PipelineError(f"{where}: lambda_ii must be 0 (no trips within a zone)")
    if lam.sum() <= 0:
        raise PipelineError(f"{where}: every arrival rate is 0")


def validate_travel_times(tt: np.ndarray, where: str) -> np.ndarray:
    if not np.isfinite(tt).all():
        raise PipelineError(f"{where}: travel times must be finite numbers (found NaN or inf)")
    if (np.abs(tt - np.rint(tt)) > 1e-9).any():
        raise PipelineError(f"{where}: travel times must be whole seconds")
    tt = np.rint(tt).astype(np.int64)
    if (np.diag(tt) != 0).any():
        raise PipelineError(f"{where}: t_ii must be 0")
    off = ~np.eye(len(tt), dtype=bool)
    if (tt[off] < 1).any():
        i, j = np.argwhere((tt < 1) & off)[0]
        raise PipelineError(f"{where}: travel time {tt[i, j]} s at row {i}, column {j}; off the diagonal it must be >= 1 s")
    if tt.max() > MAX_TRAVEL_TIME_S:
        raise PipelineError(f"{where}: travel time {tt.max()} s exceeds the supported {MAX_TRAVEL_TIME_S} s")
    return tt


def validate_distances(dist: np.ndarray, where: str) -> None:
    if not np.isfinite(dist).all():
        raise PipelineError(f"{where}: distances must be finite numbers (found NaN or inf)")
    if (dist < 0).any():
        raise PipelineError(f"{where}: negative distance")
    if (np.diag(dist) != 0).any():
        raise PipelineError(f"{where}: d_ii must be 0")


def _read_zones(path: Path) -> tuple[tuple[int, ...], tuple[str, ...], np.ndarray, np.ndarray]:
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        raise PipelineError(f"{path}: file not found (run the demand stage first)") from None
    need = ["LocationID", "name", "lat", "lon", "pickups"]
    header = list(rows[0].keys()) if rows else []
    missing = [c for c in need if c not in header]
    if missing:
        raise PipelineError(f"{path}: missing column(s) {', '.join(missing)} (expected {','.join(need)})")
    try:
        ids = tuple(int(r["LocationID"]) for r in rows)
        lat = np.array([float(r["lat"]) for r in rows])
        lon = np.array([float(r["lon"]) for r in rows])
    except (TypeError, ValueError):
        raise PipelineError(f"{path}: LocationID must be an integer and lat/lon numbers") from None
    if len(ids) < 2:
        raise PipelineError(f"{path}: need at least 2 zones, found {len(ids)}")
    if len(set(ids)) != len(ids):
        raise PipelineError(f"{path}: duplicate LocationID")
    return ids, tuple(r["name"] for r in rows), lat, lon


def load_model_dir(model_dir: str | Path, fleet: int = 1000) -> Scenario:
    """Read and validate a demand-model directory (the ``demand`` stage's output)."""
    d = Path(model_dir)
    if not d.is_dir():
        raise PipelineError(f"{d}: demand model directory not found (run the demand stage, or pass --model-dir)")
    ids, names, lat, lon = _read_zones(d / ZONES_FILE)

    path = d / RATE_FILE
    rid, lam = read_matrix_csv(path)
    _check_square(path, rid, ids, lam)
    validate_rates(lam, str(path))

    path = d / TRAVEL_TIME_FILE
    tid, tt = read_matrix_csv(path)
    _check_square(path, tid, ids, tt)
    tt = validate_travel_times(tt, str(path))

    path = d / DISTANCE_FILE
    did, dist = read_matrix_csv(path)
    _check_square(path, did, ids, dist)
    validate_distances(dist, str(path))

    path = d / MODEL_FILE
    meta = read_json(path)
    speed = meta.get("speed_mph") if isinstance(meta, dict) else None
    if not isinstance(speed, (int, float)) or isinstance(speed, bool) or not speed > 0 or not math.isfinite(speed):
        raise PipelineError(f"{path}: expected a positive number 'speed_mph', got {speed!r}")
    return Scenario(
        zone_ids=ids, names=names, lam=lam.astype(np.float64), tt=tt, dist=dist.astype(np.float64),
        speed_mph=float(speed), fleet=int(fleet), source=str(d), lat=lat, lon=lon,
    )


# ------------------------------------------------------------------- paper-like
def travel_times_from_distance(dist: np.ndarray, speed_mph: float) -> np.ndarray:
    """t_ij = round(d_ij / speed * 3600) seconds, at least 1 s off the diagonal."""
    tt = np.rint(dist / speed_mph * 3600.0).astype(np.int64)
    off = ~np.eye(len(dist), dtype=bool)
    tt[off] = np.maximum(tt[off], 1)
    np.fill_diagonal(tt, 0)
    return tt


def gravity_rates(pickups: np.ndarray, dist: np.ndarray, total_rate: float, deterrence_miles: float) -> np.ndarray:
    """Production-constrained gravity model of lambda_ij.

    Each origin's total rate is proportional to its pickups (so the origin
    shares are the paper's 8-9 AM demand table), and its destinations are
    chosen with weight exp(-d_ij / deterrence_miles), j != i, with no
    attraction term. Demand is therefore asymmetric: busy pickup zones are net
    sources of passengers and drain vehicles, as in the morning rush.
    """
    w = np.exp(-dist / deterrence_miles)
    np.fill_diagonal(w, 0.0)
    w /= w.sum(axis=1, keepdims=True)
    origin_rate = pickups / pickups.sum() * total_rate
    return origin_rate[:, None] * w


def paper_like_scenario(
    fleet: int = 1000,
    speed_mph: float = 10.0,
    expected_arrivals: float = PAPER_EXPECTED_ARRIVALS,
    horizon_s: int = PAPER_HORIZON_S,
    deterrence_miles: float = 2.0,
) -> Scenario:
    """The paper's 20 Midtown zones with a gravity-model demand.

    d is the paper's distance table, t = round(d / speed * 3600) and lambda
    comes from :func:`gravity_rates` with the zones' 8-9 AM pickups, scaled so
    that ``expected_arrivals`` passengers arrive in ``horizon_s`` seconds. The
    deterrence of 2 miles gives a mean trip of about 1.1 mi (6.4 min), so that,
    as in the paper, 1000 vehicles are ample (MaxWeight waits well under a
    minute) and 600 are tight (a few minutes); with 1 mile the 600 fleet is
    hardly loaded, with uniform destinations it is overloaded.
    """
    ids, dist = read_matrix_csv(PAPERDATA / "distance_miles_20_zones.csv")
    demand = {}
    with open(PAPERDATA / "zone_demand_8to9am_weekdays_dec1to21_2019.csv", newline="") as f:
        for row in csv.DictReader(f):
            demand[int(row["LocationID"])] = float(row["pickups"])
    pickups = np.array([demand[i] for i in ids])
    lam = gravity_rates(pickups, dist, expected_arrivals / horizon_s, deterrence_miles)
    return Scenario(
        zone_ids=tuple(ids), names=tuple(f"zone {i}" for i in ids), lam=lam,
        tt=travel_times_from_distance(dist, speed_mph), dist=dist, speed_mph=float(speed_mph),
        fleet=int(fleet), source="paper-like",
    )


def write_model_dir(scenario: Scenario, out: str | Path) -> Path:
    """Write ``scenario`` as a demand-model directory in the demand stage's format."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ids = list(scenario.zone_ids)
    lat = scenario.lat if scenario.lat is not None else np.zeros(scenario.n)
    lon = scenario.lon if scenario.lon is not None else np.zeros(scenario.n)
    pickups = scenario.lam.sum(axis=1) * 3600.0
    with open(out / ZONES_FILE, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["LocationID", "name", "lat", "lon", "pickups"])
        for k, i in enumerate(ids):
            w.writerow([i, scenario.names[k], f"{lat[k]:.6f}", f"{lon[k]:.6f}", f"{pickups[k]:.3f}"])
    with np.errstate(divide="ignore"):
        inter = np.where(scenario.lam > 0, 1.0 / scenario.lam, np.inf)
    write_matrix_csv(out / RATE_FILE, ids, scenario.lam, fmt="{:.10g}")
    write_matrix_csv(out / INTERARRIVAL_FILE, ids, inter, fmt="{:.10g}")
    trip = scenario.tt.astype(float)
    np.fill_diagonal(trip, np.nan)
    write_matrix_csv(out / TRIP_TIME_FILE, ids, trip)
    write_matrix_csv(out / DISTANCE_FILE, ids, scenario.dist, fmt="{:.10g}")
    write_matrix_csv(out / TRAVEL_TIME_FILE, ids, scenario.tt, fmt="{:.0f}")
    write_json(out / MODEL_FILE, {"source": scenario.source, "speed_mph": scenario.speed_mph, "units": {
        "arrival_rate": "passengers per second", "travel_time": "seconds", "distance": "miles"}})
    return out
