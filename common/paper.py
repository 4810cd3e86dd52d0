"""The paper's published results (``paper/results_fleet_<m>.csv``, its Tables 1 and 2), as the stages
and reports put them beside ours.

Columns: ``algorithm``, ``alpha`` (PPO's rows only), ``avg_wait_min``, ``rebalance_trips``,
``avg_evmt`` (empty miles per rebalancing trip), ``rel_cost_wait``, ``rel_evmt`` (relative to MaxWeight).
"""

from __future__ import annotations

import csv
import math

from common.errors import UserError
from common.paths import PAPER_DIR

#: The paper's MaxWeight totals, the baseline of its relative columns (Tables 1 and 2's captions).
MAXWEIGHT_TOTALS = {1000: {"total_wait_min": 25971, "evmt_miles": 15272},
                    600: {"total_wait_min": 198957, "evmt_miles": 15716}}


def rows(fleet: int) -> list[dict]:
    """The paper's rows for a fleet, numbers as floats (None where empty); [] for a fleet it does not report."""
    path = PAPER_DIR / f"results_fleet_{fleet}.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        out = list(csv.DictReader(f))
    for r in out:
        for k, v in r.items():
            if k != "algorithm":
                try:
                    r[k] = float(v) if v not in ("", None) else None
                except ValueError:
                    raise UserError(f"{path}: column {k!r} of {r['algorithm']}: not a number ({v!r})") from None
    return out


def table(fleet: int, alpha: float) -> dict[str, dict]:
    """The paper's rows for a fleet by algorithm, PPO's at ``alpha`` (none if the paper has no such alpha)."""
    out = {}
    for r in rows(fleet):
        if r["algorithm"] == "PPO":
            if r["alpha"] is not None and math.isclose(r["alpha"], alpha):
                out["PPO"] = r
        else:
            out[r["algorithm"]] = r
    return out
