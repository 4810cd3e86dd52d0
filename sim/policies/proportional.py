"""Proportional (the paper's Section 5.4.3).

Paper: a station j with extra empty vehicles (v_j - p_j > 0) sends to each
i in Neighbor(j) the share y_ji = (v_j - p_j) * p_i / sum_{i' in Neighbor(j)} p_i'
of them; nothing when the neighbourhood has no waiting passenger.

Our reading: after matching, v_j is exactly the extra v_j - p_j and p_i the
passengers still waiting, so the quotas are q_ji = v_j p_i / S_j with
S_j = sum of p over Neighbor(j). Integers by the largest-remainder method:
each i gets floor(q_ji), and the v_j - sum floor(q_ji) vehicles left over go
one each to the neighbours with the largest fractional parts (ties: the nearer
neighbour). The arithmetic is exact integer arithmetic (floor and remainder of
v_j p_i by S_j), so sum_i y_ji = v_j whenever S_j > 0: all spare vehicles
are dispatched, which never exceeds the spare. Every origin decides
independently from the same p.
"""

from __future__ import annotations

import numpy as np

from sim.jit import numba
from sim.policies.base import Decision, Policy, moves_to_y
from sim.policies.kernels import compiled


@numba.njit(cache=True, nogil=True)
def proportional_kernel(p, v, nbr, moves, scratch):
    """The decision as moves (p and v read only); returns their number.

    ``moves`` needs room for n * k rows; ``scratch`` is (2, k).
    """
    n = p.shape[0]
    k = nbr.shape[1]
    rem = scratch[0]
    give = scratch[1]
    m = 0
    for j in range(n):
        s = v[j]
        if s <= 0:
            continue
        total = 0
        for c in range(k):
            total += p[nbr[j, c]]
        if total == 0:
            continue
        left = s
        for c in range(k):
            share = s * p[nbr[j, c]]
            give[c] = share // total
            left -= share // total
            rem[c] = share % total
        while left > 0:
            best = -1
            for c in range(k):
                if rem[c] > 0 and (best < 0 or rem[c] > rem[best]):
                    best = c
            give[best] += 1
            rem[best] = 0
            left -= 1
        for c in range(k):
            if give[c] > 0:
                moves[m, 0] = j
                moves[m, 1] = nbr[j, c]
                moves[m, 2] = give[c]
                m += 1
    return m


@compiled
def _kernel(need, spare, nbr, dist, kparams, moves, scratch):
    return proportional_kernel(need, spare, nbr, moves, scratch)


class Proportional(Policy):
    name = "Proportional"
    color = "#b8860b"
    kernel = _kernel

    def decide(self, d: Decision) -> np.ndarray:
        k = self.nbr.shape[1]
        moves = np.zeros((self.n * k, 3), np.int64)
        m = proportional_kernel(np.asarray(d.p, np.int64), np.asarray(d.v, np.int64), self.nbr, moves,
                                np.empty((2, k), np.int64))
        return moves_to_y(moves[:m], self.n)
