"""The network the simulator runs on: zones, demand, travel times and distances.

A :class:`Scenario` is the paper's Section 3 data for one run: ``n`` zones (the
stations), the Poisson arrival rates ``lam[i, j]`` = lambda_ij (passengers per
second from i to j, lambda_ii = 0), the deterministic travel times
``tt[i, j]`` = t_ij (whole seconds, 0 on the diagonal, >= 1 elsewhere), the
distances ``dist[i, j]`` = d_ij (miles), the speed used to turn one into the
other, and the fleet size ``fleet`` = m.

Time bins (:mod:`common.contracts.demand_model`, schema version 2). A scenario may carry the
model's time-of-day bins: ``bins`` ([start, end) seconds after midnight, contiguous)
and ``bin_lam[b]`` = lambda_ij(b), constant within bin b. Episode time 0 is the
first bin's start, so bin b begins at step ``bin_offsets_s[b]``, and an episode
may last at most ``span_s`` (the first bin's start to the last bin's end):
:meth:`Scenario.check_horizon` says so in one line. ``lam`` is then the bins'
length-weighted mean (the model's ``rate``), what a reader of one matrix gets.
With one bin (``bins`` empty or one window, ``bin_lam`` None) ``lam`` is the
rate and, as the paper assumes, it holds over any horizon: nothing changes.

The simulator has no demand of its own: a scenario comes from a demand-model
directory (:func:`load_model_dir`, through the contract in
:mod:`common.contracts.demand_model`) or from arrays a caller builds (tests). 
:meth:`Scenario.to_model` turns one back into a :class:`~common.contracts.demand_model.DemandModel`,
so tests write model directories with the same writer as the pipeline.

The fleet starts evenly spread: every zone gets ``m // n`` idle vehicles and
the ``m % n`` remaining ones go, one each, to the first zones in matrix order
(the row order of ``zones.csv``); see :meth:`Scenario.initial_vehicles`.
"""

from __future__ import annotations

import re

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from common.contracts import demand_model
from common.contracts.demand_model import DemandModel, TimeBins, clock
from common.errors import UserError


def bins_text(bins: tuple[tuple[int, int], ...]) -> str:
    """Bins as one short phrase (e.g. "16 bins 06:00:00-22:00:00"; "one bin" when unstated)."""
    if not bins:
        return "one bin"
    return f"{len(bins)} bin{'s' if len(bins) > 1 else ''} {clock(bins[0][0])}-{clock(bins[-1][1])}"


#: The most passengers an episode may expect: the simulator keeps about 40 bytes per passenger in every
#: episode of a batch (eight in training), so this is about 3 GiB a batch; the paper's episode has 46,377.
MAX_EXPECTED_ARRIVALS = 10_000_000


def check_horizon(horizon_s: int, span_s: int | None, bins: tuple[tuple[int, int], ...]) -> int:
    """``horizon_s``, or a one-line UserError naming it, the span and the bins where it runs past them."""
    if span_s is not None and horizon_s > span_s:
        raise UserError(f"sim.horizon_s = {horizon_s} s is longer than the {span_s} s span of the demand model's "
                        f"{bins_text(bins)}: an episode must end within its bins (set sim.horizon_s <= {span_s})")
    return int(horizon_s)


@dataclass(frozen=True, eq=False)
class Scenario(TimeBins):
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
    bins: tuple[tuple[int, int], ...] = ()  # [start, end) seconds after midnight; () = one bin of unstated time
    bin_lam: np.ndarray | None = field(default=None, repr=False)  # (B, n, n) lambda_ij(b), B >= 2; None: one bin

    def __post_init__(self) -> None:
        for name in ("lam", "tt", "dist", "bin_lam"):
            arr = getattr(self, name)
            if arr is not None:
                arr.setflags(write=False)
        if self.fleet < 0:
            raise UserError(f"fleet size must be >= 0, got {self.fleet}")
        shape = (len(self.bins), self.n, self.n)
        if self.bin_lam is not None and (len(self.bins) < 2 or self.bin_lam.shape != shape):
            raise ValueError(f"bin_lam has shape {self.bin_lam.shape}, expected {shape} for two or more bins")
        if self.bin_lam is None and len(self.bins) > 1:
            raise ValueError(f"{len(self.bins)} bins but no rate matrix per bin (bin_lam)")

    # ------------------------------------------------------------------ time bins
    # n_bins, rates, bin_offsets_s and span_s: TimeBins, over lam and bin_lam
    RATE, BIN_RATES = "lam", "bin_lam"

    @property
    def day_start_s(self) -> int | None:
        """Seconds after midnight of episode step 0 (the first bin's start); None when unstated."""
        return int(self.bins[0][0]) if self.bins else None

    def bins_text(self) -> str:
        """The bins as one short phrase, for messages and reports (e.g. "16 bins 06:00:00-22:00:00")."""
        return bins_text(self.bins)

    def check_horizon(self, horizon_s: int) -> int:
        """``horizon_s``, or a one-line UserError where it runs past the span of a multi-bin model, or where
        its episodes would expect more passengers than :data:`MAX_EXPECTED_ARRIVALS`."""
        horizon_s = check_horizon(horizon_s, self.span_s, self.bins)
        expected = self.expected_arrivals(horizon_s)
        if not expected <= MAX_EXPECTED_ARRIVALS:
            raise UserError(f"the demand model's arrival rates give {expected:,.0f} expected passengers per "
                            f"{horizon_s} s episode; at most {MAX_EXPECTED_ARRIVALS:,} can be simulated (each costs "
                            "about 40 bytes in every episode of a batch; the paper's episode has 46,377): check "
                            "the model's arrival_rate_per_s.csv, or shorten sim.horizon_s")
        return horizon_s

    def bin_of_step(self, t: np.ndarray) -> np.ndarray:
        """The bin index of each episode step in ``t``."""
        return np.searchsorted(self.bin_offsets_s, np.asarray(t), side="right") - 1

    @property
    def n(self) -> int:
        return len(self.zone_ids)

    @property
    def total_rate(self) -> float:
        """Sum of lambda_ij: passengers per second over the whole network (with bins: the mean rate's)."""
        return float(self.lam.sum())

    @property
    def max_travel_time(self) -> int:
        """t_max, the longest travel time in seconds."""
        return int(self.tt.max())

    def expected_arrivals(self, horizon_s: int) -> float:
        """Mean passengers in ``horizon_s`` steps (with bins: each bin's rate over its part of them)."""
        if self.bin_lam is None:
            return self.total_rate * horizon_s
        starts = self.bin_offsets_s
        ends = np.append(starts[1:], self.span_s)
        steps = np.clip(np.minimum(ends, horizon_s) - starts, 0, None)
        return float((self.bin_lam.sum(axis=(1, 2)) * steps).sum())

    def with_fleet(self, fleet: int) -> Scenario:
        return replace(self, fleet=int(fleet))

    def initial_vehicles(self) -> np.ndarray:
        """Idle vehicles per zone at t = 0: m // n each, the remainder to the first zones."""
        base, rem = divmod(self.fleet, self.n)
        v0 = np.full(self.n, base, dtype=np.int64)
        v0[:rem] += 1
        return v0

    def neighbor_count(self, k: int | str) -> int:
        """k of Neighbor(i) as a number: ``"all"`` is every other zone, n - 1; ``"min(K, n-1)"`` caps K there."""
        if k == "all":
            return self.n - 1
        if isinstance(k, str) and (m := re.fullmatch(r"min\(\s*(\d+)\s*,\s*n\s*-\s*1\s*\)", k)):
            return min(int(m[1]), self.n - 1)
        return int(k)

    def neighbors(self, k: int | str) -> np.ndarray:
        """Neighbor(i): the k zones nearest to i by travel time, nearest first (``"all"``: k = n - 1).

        Row i of the (n, k) result excludes i itself. Ties in t_ij are broken by
        d_ij, then by matrix order, so the result is deterministic.
        """
        n = self.n
        k = self.neighbor_count(k)
        if not 1 <= k <= n - 1:
            raise UserError(f"sim.neighbors must be between 1 and n - 1 = {n - 1}, got {k}")
        out = np.empty((n, k), dtype=np.int64)
        idx = np.arange(n)
        for i in range(n):
            others = idx[idx != i]
            order = np.lexsort((others, self.dist[i, others], self.tt[i, others]))
            out[i] = others[order[:k]]
        return out

    @classmethod
    def from_model(cls, model: DemandModel, fleet: int = 1000, source: str = "") -> Scenario:
        return cls(
            zone_ids=model.zone_ids, names=model.names, lam=model.rate, tt=model.travel_time,
            dist=model.distance, speed_mph=model.speed_mph, fleet=int(fleet), source=source or "model",
            lat=model.lat, lon=model.lon, bins=tuple(model.bins), bin_lam=model.bin_rates,
        )

    def to_model(self, info: dict | None = None) -> DemandModel:
        """This scenario as a demand model (pickups per hour from lambda; lat/lon 0 when unknown)."""
        zeros = np.zeros(self.n)
        return DemandModel(
            zone_ids=self.zone_ids, names=self.names,
            lat=self.lat if self.lat is not None else zeros, lon=self.lon if self.lon is not None else zeros,
            pickups=np.rint(self.lam.sum(axis=1) * 3600.0).astype(np.int64), rate=self.lam,
            distance=self.dist, travel_time=self.tt, speed_mph=self.speed_mph,
            info={"source": self.source, **(info or {})}, bins=self.bins, bin_rates=self.bin_lam,
        )


def load_model_dir(model_dir: str | Path, fleet: int = 1000) -> Scenario:
    """Read and validate a demand-model directory (the ``demand`` stage's output)."""
    return Scenario.from_model(demand_model.read(model_dir), fleet=fleet, source=str(model_dir))


def write_model_dir(scenario: Scenario, out: str | Path) -> Path:
    """Write ``scenario`` as a demand-model directory with the contract's writer."""
    return demand_model.write(scenario.to_model(), out)
