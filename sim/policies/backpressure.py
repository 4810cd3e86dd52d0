"""Mirror BackPressure (Kanoria & Qian) as the paper's Section 5.4.2 states it, in the readings it allows.

Paper: score_ji[t] = f(v_j[t]) - d_ji, f "an increasing function, called score
function, of queue length"; to node i an empty vehicle is sent from
j* = argmax_{j in Neighbor(i)} score_ji if that maximum is positive, and from
nowhere otherwise. The text leaves open which nodes i pull, whether i's own
supply enters the score, the shape of f and its scale; each is a ``sim``
parameter (``backpressure_pull``, ``backpressure_f``,
``backpressure_scale_miles``). Every reading has f(0) = 0, sends only a node's
own idle vehicles (sum_j y_ij <= v_i, y_ii = 0) and moves one vehicle at a
time, re-scoring after each.

``backpressure_pull``: which nodes pull, and on what score.

* ``waiting``: only nodes with waiting passengers (after matching p_i > 0,
  hence v_i = 0), one vehicle per waiting passenger, on the paper's
  score f(v_j) - d_ji. In Kanoria & Qian the score of moving supply from j
  to i is f(v_j) - f(v_i) - cost, and with v_i = 0, f(0) = 0 it is exactly the
  paper's formula, which is why that formula can carry no v_i; the paper's
  MaxWeight, beside it, also pulls only to queues. The needy node with the
  longest remaining queue (ties: lower index) pulls from its best-scoring
  neighbour, v_j counting the vehicles j still has to spare; a node stops
  when its queue is covered or its best score is <= 0.
* ``all``: every node may pull while some neighbour's score is positive: the
  text defines j* for every node i and limits dispatch only by the sign of
  the score, and backpressure (Tassiulas & Ephremides; Kanoria & Qian) moves
  supply along every positive pressure gradient, not only into empty queues.
  For that, i's own supply must enter the score, in the mirror form
  score_ji = f(L_j) - f(L_i') - d_ji: L_j = vehicles at j (its idle not yet
  sent plus those sent to it in this decision beyond its queue), L_i' = the
  vehicles i holds once this one arrives, i.e. 0 while i still has a waiting
  passenger for it (a needy node scores exactly the paper's f(v_j) - d_ji)
  and L_i + 1 otherwise. At each step the pair (j, i) with the largest
  positive score over all i and j in Neighbor(i) moves (ties: lower i, then
  nearer j), until no score is positive: vehicles flow down the gradient of f
  until the remaining differences no longer pay for the distance.
* ``all_before``: the same, with i's level before the move, L_i' = L_i (0
  while a passenger waits): the literal f(v_j) - f(v_i) - d_ji on the current
  levels. It moves one vehicle more per gradient, and it is not a descent: a
  node that has just received can send one of its own idle vehicles straight
  back when f(L_j) - f(L_j - 1) + f(L_i + 1) - f(L_i) > 2 d_ji, so y_ij and
  y_ji may both be positive within one decision. A linear f with beta above
  the shortest distances does this massively: many of its trips are such
  exchanges (docs/paper.md). Where f's increments at >= 1 vehicle stay below
  the shortest distance, as with the default (sqrt, 0.25 mi: at most 0.10 mi
  against the 0.18 mi of the paper's table), no vehicle can be sent straight back.

Termination (every pull). Each move sends one of the origin's own idle
vehicles, and nothing gives a node idle vehicles back during the decision, so
a decision makes at most sum_i v_i moves, and ``moves`` (sum v + 1 rows) holds
them. For ``all`` there is more: with net supply s_i = L_i - p_i and the convex
H(s) = sum_{u=1..s} f(u) (0 for s <= 0), a move j -> i changes
Phi = sum_i H(s_i) by f((s_i + 1)^+) - f(s_j) = -(score + d_ji) < -d_ji, so the
decision is a greedy descent of Phi + (empty miles): no state repeats, and no
vehicle bounces back and forth. (With ``all_before`` the change is
f(s_i + 1) - f(s_i) - score - d_ji, which can be >= 0: only the vehicle count
bounds it.)

``backpressure_f``: the shape of f, in miles (beta = ``backpressure_scale_miles``
per unit of f). Kanoria & Qian's f is a mirror map, the gradient of a strictly
convex regulariser of the supply distribution; the readings are the standard
ones:

* ``log``: beta ln(1 + v), the entropic mirror map (the +1 gives f(0) = 0):
  under ``waiting`` a vehicle is fetched from d miles only if its origin holds
  more than exp(d / beta) - 1 spare vehicles.
* ``linear``: beta v, the Euclidean mirror map, i.e. classical backpressure on
  queue differences: every vehicle of difference is worth beta miles.
* ``sqrt``: beta sqrt(v), the gradient of the power regulariser
  (2/3) v^(3/2), between the two (a vehicle is fetched from d miles by a
  needy node only from an origin with more than (d / beta)^2 vehicles).

Which reading (the ``readings`` stage, :mod:`sim.readings`). Every reading is run
on the paper's own test episode (its 20 zones, lambda from the authors'
published interarrival table, d from its distance table, t = d at 10 mph,
46,377 arrivals, k = 19) at fleets 1000 and 600 and compared with the paper's
BackPressure (35,362 trips of 0.55 mi, 0.75 min wait; 19,418 trips of 0.53 mi,
19.92 min) by the mean absolute log-ratio of those six numbers. The default is
the closest, ``all_before``, ``sqrt``, beta = 0.25 mi, and the pull rules that
only fetch for waiting passengers are far from it: the paper's BackPressure is
a rule that pulls to every node but serves far queues poorly, so that at fleet
600 it waits several times as long as its MaxWeight. What none reproduces is
the paper's trip count at fleet 1000 without exchanges: only ``all_before``
with a linear f gets there, by exchanging vehicles back and forth between near
zones, and it then serves almost every passenger at once. The waits are
sensitive to beta near the default, where the largest supplies just reach the
far queues. The scores and the figures of each reading are in docs/paper.md
(and, for a run, in ``results/readings/backpressure.json`` and its report).
"""

from __future__ import annotations

import math

import numpy as np

from common.errors import UserError
from sim.jit import numba
from sim.policies.base import Decision, Policy, moves_to_y
from sim.policies.kernels import append_move, compiled, longest_queue, send_one

_U = np.uintp

PULLS = ("waiting", "all", "all_before")  # backpressure_pull, in kernel-code order
SHAPES = ("log", "linear", "sqrt")  # backpressure_f, in kernel-code order
_WAITING, _ALL, _ALL_BEFORE = 0, 1, 2
_LINEAR, _SQRT = 1, 2


@numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")
def score_f(v, beta, shape) -> float:
    """f(v) in miles: beta ln(1 + v) (shape 0), beta v (1) or beta sqrt(v) (2)."""
    if shape == _LINEAR:
        return beta * v
    if shape == _SQRT:
        return beta * math.sqrt(v)
    return beta * math.log1p(v)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _pull_waiting(need, spare, nbr, dist, beta, shape, moves):
    m = 0
    k = nbr.shape[1]
    while True:
        i = longest_queue(need)
        if i < 0:
            return m
        ui = _U(i)
        j = -1
        best = 0.0
        for c in range(k):
            cand = _U(nbr[ui, c])
            if spare[cand] > 0:
                score = score_f(spare[cand], beta, shape) - dist[cand, ui]
                if score > best:
                    best = score
                    j = nbr[ui, c]
        if j < 0:
            need[ui] = 0  # no positive score: give node i up
            continue
        m = send_one(moves, m, j, i, need, spare)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _pull_all(need, spare, nbr, dist, beta, shape, after, moves):
    """after = 1: the destination's level once the vehicle is there (``all``), 0: before (``all_before``)."""
    n, k = nbr.shape
    level = spare.copy()  # L_i: own idle not yet sent + vehicles sent to i beyond its queue
    f_from = np.empty(n)  # f(L_j), the origin's term
    f_to = np.empty(n)  # f(L_i + after), the destination's term (0 while a passenger waits for the vehicle)
    for a in range(n):
        f_from[a] = score_f(level[a], beta, shape)
        f_to[a] = 0.0 if need[a] > 0 else score_f(level[a] + after, beta, shape)
    m = 0
    while True:
        best = 0.0
        bi = -1
        bj = -1
        for i in range(n):
            ui = _U(i)
            for c in range(k):
                j = _U(nbr[ui, c])
                if spare[j] > 0:
                    score = f_from[j] - f_to[ui] - dist[j, ui]
                    if score > best:
                        best = score
                        bi = i
                        bj = nbr[ui, c]
        if bi < 0:
            return m  # no positive score left (termination: see the module docstring)
        m = append_move(moves, m, bj, bi)
        uj, ui = _U(bj), _U(bi)
        spare[uj] -= 1
        level[uj] -= 1
        f_from[uj] = score_f(level[uj], beta, shape)
        f_to[uj] = score_f(level[uj] + after, beta, shape)  # j had spare, so no queue
        if need[ui] > 0:
            need[ui] -= 1  # the vehicle is for a waiting passenger: i's level stays 0
            if need[ui] == 0:
                f_to[ui] = score_f(after, beta, shape)
        else:
            level[ui] += 1
            f_from[ui] = score_f(level[ui], beta, shape)
            f_to[ui] = score_f(level[ui] + after, beta, shape)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def backpressure_kernel(need, spare, nbr, dist, kparams, moves):
    """The decision for need = p and spare = v (both consumed) as moves; returns their number.

    dist[j, i] = d_ji in miles; kparams = (beta [miles], pull code, f code) as
    :meth:`BackPressure.kernel_params` gives them; ``moves`` as in MaxWeight's kernel.
    """
    beta = kparams[0]
    pull = int(kparams[1])
    shape = int(kparams[2])
    if pull == _ALL:
        return _pull_all(need, spare, nbr, dist, beta, shape, 1, moves)
    if pull == _ALL_BEFORE:
        return _pull_all(need, spare, nbr, dist, beta, shape, 0, moves)
    return _pull_waiting(need, spare, nbr, dist, beta, shape, moves)


@compiled
def _kernel(need, spare, nbr, dist, kparams, moves, scratch):
    return backpressure_kernel(need, spare, nbr, dist, kparams, moves)


class BackPressure(Policy):
    name = "BackPressure"
    color = "#2e8b57"
    kernel = _kernel

    def __init__(self, scenario, config):
        super().__init__(scenario, config)
        for key, allowed in (("backpressure_pull", PULLS), ("backpressure_f", SHAPES)):
            if getattr(self.config.sim, key) not in allowed:
                raise UserError(f"BackPressure: {key} must be one of {', '.join(allowed)}, "
                                f"got {getattr(self.config.sim, key)!r}")
        if not self.beta > 0:
            raise UserError(f"BackPressure: backpressure_scale_miles must be > 0, got {self.beta}")

    @property
    def beta(self) -> float:
        return float(self.config.sim.backpressure_scale_miles)

    @property
    def pull(self) -> str:
        return str(self.config.sim.backpressure_pull)

    @property
    def shape(self) -> str:
        return str(self.config.sim.backpressure_f)

    def kernel_params(self) -> np.ndarray:
        return np.array([self.beta, float(PULLS.index(self.pull)), float(SHAPES.index(self.shape))])

    def decide(self, d: Decision) -> np.ndarray:
        moves = np.zeros((int(np.sum(d.v)) + 1, 3), np.int64)
        m = backpressure_kernel(
            np.array(d.p, np.int64), np.array(d.v, np.int64), self.nbr,
            np.ascontiguousarray(self.scenario.dist), self.kernel_params(), moves,
        )
        return moves_to_y(moves[:m], self.n)
