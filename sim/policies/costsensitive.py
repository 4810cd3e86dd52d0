"""CostSensitive (Zhang & Pavone 2016), as the paper's Section 5.4.4 writes it.

Paper: with M the number of vehicles in the system, the desired number of
vehicles per station is v^d = floor((M - sum_i max(p_i - v_i, 0)) / n), and y
solves the integer linear program

    minimise  sum_ij t_ij y_ij
    s.t.      v_i + sum_{j != i} (y_ji - y_ij) >= v^d   for every station i.

Our reading of M and v_i. Read literally with M = the fleet and v_i = the
idle vehicles, the program is almost never feasible: most of the fleet is on
the road, so sum_i v_i is far below n v^d. The accounting has to use one set
of vehicles on both sides, so we take v_i = the vehicles *available soon* at
i: idle there now plus those arriving there (occupied or empty) before the
next decision, i.e. within ``sim.costsensitive_lookahead_intervals`` (H,
default 1) rebalancing intervals; and M = sum_i v_i, the vehicles available
soon in the whole system. Then v^d = floor((M - sum_i max(p_i - v_i, 0)) / n)
is an even share of those vehicles net of the passengers they cannot cover,
and sum_i v^d <= M, so the program is feasible whenever the idle vehicles can
be moved where needed. (Zhang & Pavone's "owned" vehicles, idle plus *all*
vehicles en route, for which M is the fleet exactly, count passenger trips
still far from their destination as supply there, which lets queues build at
the pickup-heavy zones until the policy stops rebalancing even at a fleet
where the paper's CostSensitive does well. With H = 1 our reading keeps only
the vehicles that can serve soon and gives the paper's pattern: best waits at fleet 1000,
collapse at 600, where the unmet passengers exceed M and v^d drops to 0;
docs/paper.md has the evidence.) Only idle vehicles
can be moved: y_ij >= 0 integer with sum_j y_ij <= idle_i, over all pairs
i != j (the paper's program is over the complete graph, not Neighbor(i)).
``sim.costsensitive_pairs: surplus_to_short`` solves the sparser program of
:mod:`sim.policies.transport` (only from stations above v^d to stations below
it; see benchmarks/bench_sim.py for its cost on large networks).

The program, its elastic form where the idle vehicles cannot meet v^d, the
tie-breaking, the solver (HiGHS, batched over episodes) and the counters are
:mod:`sim.policies.transport`'s: here s_i = v_i and g_i = v^d for every i, with
the time limit ``sim.costsensitive_time_limit_s``.
"""

from __future__ import annotations

import numpy as np

from sim.policies.base import Decision
from sim.policies.transport import TargetLP


def desired_vehicles(owned: np.ndarray, p: np.ndarray) -> int:
    """v^d = floor((M - sum_i max(p_i - v_i, 0)) / n) with v_i = ``owned`` and M = sum_i v_i."""
    unmet = np.maximum(p - owned, 0).sum()
    return int((owned.sum() - unmet) // len(owned))


class CostSensitive(TargetLP):
    name = "CostSensitive"
    color = "#6a4c93"

    @property
    def pairs_mode(self) -> str:
        return self.config.sim.costsensitive_pairs

    @property
    def time_limit_s(self) -> float:
        return float(self.config.sim.costsensitive_time_limit_s)

    @property
    def due_intervals(self) -> int:
        """Look-ahead H this policy needs in Decision.due."""
        return self.config.sim.costsensitive_lookahead_intervals

    def available(self, d: Decision) -> np.ndarray:
        """v_i: idle at i plus vehicles reaching i within H intervals."""
        H = self.due_intervals
        if d.due.shape[0] < H:
            raise ValueError(f"CostSensitive needs {H} intervals of Decision.due, got {d.due.shape[0]}")
        return np.asarray(d.v, np.int64) + np.asarray(d.due[:H], np.int64).sum(axis=0)

    def targets(self, d: Decision) -> tuple[np.ndarray, int]:
        owned = self.available(d)
        return owned, desired_vehicles(owned, np.asarray(d.p, np.int64))
