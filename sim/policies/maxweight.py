"""MaxWeight (Banerjee et al., as the paper's Section 5.4.1 states it).

Paper: "If a passenger arrives at station i and v_i[t] = 0, dispatch an empty
vehicle from j* = argmax_{j in Neighbor(i)} v_j[t] and match it with the
passenger; the dispatch continues until all passengers get matched. There is
no dispatch decision if the passengers do not queue up."

Our reading, at each decision step (after matching, so a node with waiting
passengers has no idle vehicle):

* the nodes that need vehicles are those with p_i > 0, each needing p_i;
* vehicles are sent one at a time; each goes to the node with the largest
  remaining need (ties: lower matrix index), from its neighbour j in
  Neighbor(i) with the most spare (idle, not yet dispatched) vehicles (ties:
  the nearer neighbour);
* a node whose neighbours have no spare vehicle left is skipped; the decision
  ends when every need is covered or every needy node is skipped.

Serving the longest queue first is MaxWeight's weighting; with disjoint
neighbourhoods the order is irrelevant. Each dispatched vehicle lowers the
spare of its origin, so sum_j y_ij <= v_i holds by construction.
"""

from __future__ import annotations

import numpy as np

from sim.jit import numba

from sim.policies.base import Decision, Policy, moves_to_y
from sim.policies.kernels import compiled, longest_queue, send_one

_U = np.uintp


@numba.njit(cache=True, nogil=True, boundscheck=False)
def maxweight_kernel(need, spare, nbr, moves):
    """The decision for need = p and spare = v (both consumed: scratch copies) as moves.

    Writes rows ``(origin, destination, count)`` into ``moves`` (room for sum(v)
    rows) and returns how many. On return ``spare`` holds the vehicles left idle.
    Indices are cast to unsigned so that numba skips its negative-index test.
    """
    m = 0
    k = nbr.shape[1]
    while True:
        i = longest_queue(need)
        if i < 0:
            return m
        ui = _U(i)
        j = -1
        best = 0
        for c in range(k):
            cand = nbr[ui, c]
            if spare[_U(cand)] > best:
                best = spare[_U(cand)]
                j = cand
        if j < 0:
            need[ui] = 0  # no neighbour can help: give node i up
            continue
        m = send_one(moves, m, j, i, need, spare)


@compiled
def _kernel(need, spare, nbr, dist, kparams, moves, scratch):
    return maxweight_kernel(need, spare, nbr, moves)


class MaxWeight(Policy):
    name = "MaxWeight"
    color = "#1f5f99"
    kernel = _kernel

    def decide(self, d: Decision) -> np.ndarray:
        moves = np.zeros((int(np.sum(d.v)) + 1, 3), np.int64)
        m = maxweight_kernel(np.array(d.p, np.int64), np.array(d.v, np.int64), self.nbr, moves)
        return moves_to_y(moves[:m], self.n)
