"""Why CostSensitive collapses: its target v^d over an episode, and where its vehicles wait.

CostSensitive (sim/policies/costsensitive.py) aims every station at the same number of vehicles,
v^d = floor((M - unmet) / n), whatever the station's demand. This script runs it on one Poisson
episode per fleet and prints, per fleet:

* the average wait, and the first decision at which v^d reaches 0 (from then on the program asks
  for nothing and the policy stops rebalancing, the collapse);
* the share of the vehicles available soon (idle plus due within H intervals) that stand in the
  half of the zones with the least demand, against that half's share of the demand; and
* the mean unmet passengers sum_i max(p_i - v_i, 0) and M over the episode.

Usage (after the demand stage; e.g. on the whole network, fit.top_zones: all)::

    python benchmarks/costsensitive_collapse.py --model-dir data/model --fleets 1.25x 1.5x 2x 3x
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim import fleets as fleets_mod  # noqa: E402
from sim.arrivals import sample_episode  # noqa: E402
from sim.core import BatchSim  # noqa: E402
from common.params import load  # noqa: E402
from sim.policies import PolicyConfig  # noqa: E402
from sim.schema import ReadingsView  # noqa: E402
from sim.policies.costsensitive import CostSensitive, desired_vehicles  # noqa: E402
from sim.runner import decision_batch  # noqa: E402
from sim.scenario import load_model_dir  # noqa: E402

HORIZON_S, INTERVAL_S = 36_000, 100  # the paper's 10-hour episode, decisions every 100 s


def trace(scenario, seed: int) -> dict:
    """One episode of CostSensitive with its v^d, unmet, M and low-demand share per decision."""
    policy = CostSensitive(scenario, PolicyConfig(sim=load(ReadingsView).sim))
    arrivals = sample_episode(scenario.lam, HORIZON_S, np.random.SeedSequence(seed, spawn_key=(0,)))
    sim = BatchSim(scenario, 1, HORIZON_S, INTERVAL_S, capacity=arrivals.count)
    sim.reset([arrivals])
    demand = scenario.lam.sum(axis=1)
    low = demand <= np.median(demand)
    rows = []
    while not sim.done.all():
        db = decision_batch(sim, policy.due_intervals)
        d = db.episode(0)
        owned = policy.available(d)
        p = np.asarray(d.p, np.int64)
        rows.append((desired_vehicles(owned, p), int(np.maximum(p - owned, 0).sum()), int(owned.sum()),
                     owned[low].sum() / max(owned.sum(), 1)))
        sim.step(policy.decide_batch(db))
    r = sim.result(0)
    vd, unmet, m, low_share = (np.array(c) for c in zip(*rows))
    zero = np.flatnonzero(vd <= 0)
    return {"avg_wait_min": r.avg_wait_min, "first_vd_zero": int(zero[0]) if zero.size else None,
            "decisions": len(vd), "low_share": float(low_share.mean()),
            "low_demand_share": float(demand[low].sum() / demand.sum()),
            "unmet": float(unmet.mean()), "M": float(m.mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-dir", type=Path, default=Path("data/model"))
    ap.add_argument("--fleets", type=fleets_mod.arg, nargs="+", default=["1.25x", "1.5x", "2x"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    base = load_model_dir(args.model_dir)
    sizes = fleets_mod.resolve(args.fleets, base)
    print(f"{base.n} zones; one 10-hour Poisson episode (seed {args.seed}) per fleet")
    print(f"{'fleet':>12} {'wait min':>9} {'v^d = 0 at':>11} {'mean unmet':>11} {'mean M':>8} "
          f"{'low-half share of M':>20} {'of demand':>10}")
    for spec, m in sizes.items():
        t = trace(base.with_fleet(m), args.seed)
        at = "never" if t["first_vd_zero"] is None else f"{t['first_vd_zero']}/{t['decisions']}"
        print(f"{str(spec) + f' ({m})':>12} {t['avg_wait_min']:9.2f} {at:>11} {t['unmet']:11.0f} {t['M']:8.0f} "
              f"{t['low_share']:20.3f} {t['low_demand_share']:10.3f}")


if __name__ == "__main__":
    main()
