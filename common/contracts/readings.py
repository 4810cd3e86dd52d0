"""The BackPressure readings study (``results/readings/backpressure.json``), written by the ``readings``
stage (:mod:`sim.readings`), read by the results report.

``{"readings": [{backpressure_pull, backpressure_f, backpressure_scale_miles, label, fleets: {"<m>":
{avg_wait_min, rebalance_trips, avg_evmt_per_trip}}}], "chosen": {the three keys as the sim params
set them}}``: every reading on the paper's own test episode at every fleet.
"""

from __future__ import annotations

from pathlib import Path

from common.errors import UserError
from common.io import read_json, write_json

OUT = Path("results/readings/backpressure.json")
KEYS = ("backpressure_pull", "backpressure_f", "backpressure_scale_miles")


def write(path: Path, readings: list[dict], chosen: dict) -> None:
    write_json(path, {"readings": readings, "chosen": {k: chosen[k] for k in KEYS}})


def read(path: Path = OUT) -> dict | None:
    """The readings, or None where the stage has not run."""
    if not path.exists():
        return None
    out = read_json(path)
    if not isinstance(out, dict) or not isinstance(out.get("readings"), list) or "chosen" not in out:
        raise UserError(f"{path}: not the BackPressure readings (expected 'readings' and 'chosen')")
    return out
