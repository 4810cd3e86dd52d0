"""The observed wait to pickup (``results/clean/waits.json``): the ridehailing companies' own service level.

With ``demand.arrival_time: request`` (High Volume FHV, 24-column layout) ``clean`` writes, per pickup zone
of the borough, the distribution of ``on_scene_datetime - request_datetime`` over the modelling set's trips
(the clean weekday trips requested in the bins' span): trips, those with a wait (an on-scene time, not
before the request), the mean, the quantiles :data:`QUANTILES` and a histogram of :data:`BIN_S`-second bins
up to :data:`MAX_S` (the last bin holds everything beyond), so that a reader adds zones up (the network's,
the model's) without the trips. Any other run writes the document without zones, saying why (the file is a
DVC output of every run). :func:`write` is the one writer (``pipeline.clean``), :func:`read` the one reader
(the fits report, per zone; the results report, the model's zones beside the simulated waits).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common import paths
from common.errors import UserError
from common.io import read_json, write_json

PATH = paths.FUNNEL.with_name("waits.json")
DEFINITION = "on_scene_datetime - request_datetime, seconds"
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)  # the 10th to 90th percentiles; 0.5 is the median
BIN_S = 30       # histogram bins of half a minute, a tenth of a typical wait ...
MAX_S = 1800     # ... up to half an hour; the last bin holds every longer wait
N_BINS = MAX_S // BIN_S + 1


@dataclass(frozen=True)
class ZoneWaits:
    """One pickup zone's waits."""

    location_id: int
    trips: int                        # modelling-set trips from the zone
    waits: int                        # of them with a wait (an on-scene time not before the request)
    mean_s: float | None              # None where no trip has a wait
    quantiles_s: tuple[float, ...] | None  # at QUANTILES
    histogram: tuple[int, ...]        # N_BINS counts of the waits

    @property
    def median_s(self) -> float | None:
        return None if self.quantiles_s is None else self.quantiles_s[QUANTILES.index(0.5)]

    @property
    def p90_s(self) -> float | None:
        return None if self.quantiles_s is None else self.quantiles_s[QUANTILES.index(0.9)]


@dataclass(frozen=True)
class Summary:
    """Zones added up: their trips, waits, mean wait and histogram."""

    zones: int
    trips: int
    waits: int
    mean_s: float | None
    histogram: tuple[int, ...]


@dataclass(frozen=True)
class Waits:
    zones: tuple[ZoneWaits, ...]  # by LocationID

    def of(self, ids) -> Summary:
        """The zones ``ids`` together (those of them with trips)."""
        want = set(int(z) for z in ids)
        zs = [z for z in self.zones if z.location_id in want]
        waits = sum(z.waits for z in zs)
        total = sum(z.mean_s * z.waits for z in zs if z.waits)
        hist = tuple(int(x) for x in np.sum([z.histogram for z in zs], axis=0)) if zs else (0,) * N_BINS
        return Summary(len(zs), sum(z.trips for z in zs), waits, total / waits if waits else None, hist)


def write(path: str | Path, waits: Waits | None, why: str = "") -> None:
    """The document of ``waits``, or (None) of no waits, saying ``why``."""
    if waits is None:
        doc = {"available": False, "why": why}
    else:
        doc = {"available": True, "definition": DEFINITION, "quantiles": list(QUANTILES), "bin_s": BIN_S,
               "max_s": MAX_S, "zones": [
                   {"LocationID": z.location_id, "trips": z.trips, "waits": z.waits, "mean_s": z.mean_s,
                    "quantiles_s": None if z.quantiles_s is None else list(z.quantiles_s),
                    "histogram": list(z.histogram)} for z in waits.zones]}
    write_json(path, doc)


def read(path: str | Path = PATH) -> Waits | None:
    """The waits of the document at ``path``; None where it has none; a UserError naming the file where it
    is not the document :func:`write` writes."""
    doc = read_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("available"), bool):
        raise UserError(f"{path}: expected a JSON object with 'available' true or false (rerun clean)")
    if not doc["available"]:
        return None
    if doc.get("quantiles") != list(QUANTILES) or doc.get("bin_s") != BIN_S or doc.get("max_s") != MAX_S:
        raise UserError(f"{path}: quantiles {doc.get('quantiles')}, bin_s {doc.get('bin_s')}, max_s "
                        f"{doc.get('max_s')}; this code reads {list(QUANTILES)}, {BIN_S}, {MAX_S} (rerun clean)")
    try:
        zones = tuple(ZoneWaits(int(z["LocationID"]), int(z["trips"]), int(z["waits"]),
                                None if z["mean_s"] is None else float(z["mean_s"]),
                                None if z["quantiles_s"] is None else tuple(float(q) for q in z["quantiles_s"]),
                                tuple(int(x) for x in z["histogram"])) for z in doc["zones"])
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path}: a zone's entry is not LocationID, trips, waits, mean_s, quantiles_s, histogram "
                        f"({type(exc).__name__}: {exc}; rerun clean)") from None
    for z in zones:
        if len(z.histogram) != N_BINS or sum(z.histogram) != z.waits or not 0 <= z.waits <= z.trips \
                or (z.quantiles_s is not None and len(z.quantiles_s) != len(QUANTILES)):
            raise UserError(f"{path}: zone {z.location_id}: {z.waits} waits of {z.trips} trips, histogram of "
                            f"{len(z.histogram)} bins summing to {sum(z.histogram)}; expected {N_BINS} bins "
                            "summing to the waits (rerun clean)")
    return Waits(zones)
