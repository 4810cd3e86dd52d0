"""None: never rebalance (y = 0). Vehicles move only with passengers."""

from __future__ import annotations

import numpy as np

from sim.policies.base import Decision, Policy
from sim.policies.kernels import compiled


@compiled
def _kernel(need, spare, nbr, dist, kparams, moves, scratch):
    return 0


class NoRebalancing(Policy):
    name = "None"
    color = "#7f7f7f"
    kernel = _kernel

    def decide(self, d: Decision) -> np.ndarray:
        return np.zeros((self.n, self.n), np.int64)
