"""FluidLP: the real-time rebalancing policy of Pavone, Smith, Frazzoli and Rus (2012), with targets
from the fluid solution of the calibrated demand.

Pavone et al. ("Robotic load balancing for mobility-on-demand systems", IJRR 31(7), Section 6) rebalance
every Delta by a linear program over the idle vehicles: station i's excess is its vehicles less its
outstanding customers, v^e_i = v_i - p_i; the excess of the whole system is shared out as targets
v^d_i, and the program sends the empty vehicles that bring every station up to its target with the
least empty travel time:

    minimise  sum_ij t_ij y_ij
    s.t.      v^e_i + sum_{j != i} (y_ji - y_ij) >= v^d_i,   sum_j y_ij <= idle_i,   y_ij >= 0 integer.

FleetPy and RL4AMOD ship it as the standard AMoD baseline. Unlike the paper's CostSensitive (Zhang and
Pavone 2016 as the paper writes it: every station to one share v^d of the vehicles, its queue not on
the left-hand side), a station's waiting passengers count against its supply, so a queue pulls vehicles
before any station is topped up.

Our reading.

* v_i: the vehicles available soon at i, idle now plus those arriving within one rebalancing interval
  (the vehicles that can serve before the next decision; CostSensitive's reading with H = 1, see its
  module for why not all vehicles en route).
* Targets (``reading``): with E = sum_i v^e_i, v^d_i = floor(w_i max(E, 0)), where w_i is station i's
  share of the passenger departures lambda_i = sum_j lambda_ij of the calibrated rates (of the current
  time bin): the fluid model's steady state serves every station's lambda_i, so its idle stock should
  last equally long everywhere (``arrivals``, the default). ``fluid`` weighs by the vehicle departures of
  the fluid optimum, lambda_i + sum_j r_ij (:func:`sim.fluid.min_rebalancing_flow`); ``even`` is
  Pavone et al.'s own w_i = 1/n. The three were compared on the default run's passengers
  (``python benchmarks/fluidlp_targets.py``; the figures are in docs/results.md).
* The program is :mod:`sim.policies.transport`'s, over the pairs from stations above their target to
  stations below it (exact wherever travel times obey the triangle inequality), with no time limit:
  it has at most n^2 / 4 columns and solves in milliseconds at 64 zones (benchmarks/bench_sim.py),
  faster without HiGHS's presolve.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sim.fluid import min_rebalancing_flow
from sim.policies.base import Decision, PolicyConfig
from sim.policies.transport import TargetLP
from sim.scenario import Scenario

READINGS = ("arrivals", "fluid", "even")


def target_shares(lam: np.ndarray, dist: np.ndarray, reading: str) -> np.ndarray:
    """w (n,), summing to 1: each station's share of the system's excess vehicles (module docstring)."""
    n = lam.shape[0]
    if reading == "even":
        return np.full(n, 1.0 / n)
    if reading == "arrivals":
        weight = lam.sum(axis=1)
    elif reading == "fluid":
        weight = lam.sum(axis=1) + min_rebalancing_flow(lam, dist).sum(axis=1)
    else:
        raise ValueError(f"FluidLP: unknown reading {reading!r}; expected one of {', '.join(READINGS)}")
    total = weight.sum()
    return np.full(n, 1.0 / n) if total <= 0 else weight / total


class FluidLP(TargetLP):
    name = "FluidLP"
    color = "#2a9d8f"
    reading: ClassVar[str] = "arrivals"
    due_intervals = 1  # v_i counts the vehicles due within one interval (module docstring)
    pairs_mode = "surplus_to_short"
    time_limit_s = None
    presolve = False

    def __init__(self, scenario: Scenario, config: PolicyConfig):
        super().__init__(scenario, config)
        # One row of shares per time bin; a one-bin model has one.
        self.shares = np.stack([target_shares(lam, scenario.dist, self.reading) for lam in scenario.rates])

    def targets(self, d: Decision) -> tuple[np.ndarray, np.ndarray]:
        supply = (np.asarray(d.v, np.int64) + np.asarray(d.due[:1], np.int64).sum(axis=0)
                  - np.asarray(d.p, np.int64))
        w = self.shares[int(self.scenario.bin_of_step(d.t))]
        # The shares are rounded floats (0.3 / 0.4 is 0.7499...): a margin far below 1 / n keeps floor from
        # losing a vehicle to that, and the targets still sum to at most E.
        return supply, np.floor(w * max(int(supply.sum()), 0) + 1e-9).astype(np.int64)
