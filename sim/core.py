"""The closed queueing network of the paper (Section 3), in 1-second steps, compiled with numba.

Each step t = 0, 1, ..., T-1 of an episode does, in this order:

0. passengers whose patience has run out leave their queue unserved (only
   with patience, see below);
1. vehicles due at t (trips i -> j, occupied or empty, that left at t - t_ij)
   join the idle vehicles v_j of their destination j;
2. passengers b_ij[t] (drawn in advance, see :mod:`sim.arrivals`) join the
   FCFS queue p_i of their origin;
3. x_i = min(p_i, v_i) passengers are matched, the longest-waiting first; each
   leaves with a vehicle for its own destination j and arrives t_ij later.
   A passenger's wait is (matching step - arrival step), exact in seconds.

After matching at a decision step (t = 0, Delta, 2 Delta, ..., Delta =
``interval``) the episode stops and waits for the rebalancing decision y_ij.
At that point p_i are the passengers still waiting and v_i the idle vehicles;
since at most one of them is non-zero per node, v_i equals the paper's
max(v_i - p_i, 0) (pre-matching values) and p_i its max(p_i - v_i, 0). The
decision must satisfy y_ij >= 0, y_ii = 0 and sum_j y_ij <= v_i; each empty
vehicle leaves at once, arrives t_ij later and adds d_ij to EVMT.

Patience (``sim.patience_s``; :mod:`sim.arrivals` draws it). A passenger
arriving at step a with patience tau >= 0 seconds can be matched at steps s
with s - a <= tau; if it is still waiting at its deadline d = a + floor(tau) + 1
(a + ceil(tau) for a non-integer tau), the first step at which its wait would
exceed tau, it leaves at the start of step d, before that step's vehicles and
passengers arrive, and counts as ``abandoned`` at its origin. It was in the
post-matching queue at steps a .. d-1, so its wait up to leaving is d - a
seconds. A deadline at or after T never comes. The deadlines are sorted once
per episode (``ab``), so a step checks one entry. The FCFS lists are singly
linked, so one who leaves stays in its list, flagged; p_i drops at once, and
matching skips it (lazy deletion: each is skipped at most once, as the head
moves past it). Without patience that code is not even compiled in. A flag is
the step s a passenger stopped waiting at: s + 1 matched, -(s + 1) left, 0 waiting;
time bins run these steps too, deadlines or not, for each passenger's wait.

Own trip times (``Arrivals.trip_time``: the recorded trips replayed with their
recorded durations, :mod:`sim.replay`). A passenger with trip time s_k rides
s_k steps instead of t_ij (kept in the ``TRIP`` row of ``ab``); the ring is
sized for the longest, and empty vehicles still take t_ij.

Accounting. The post-matching queue q[t] = sum_i p_i is recorded every step
(``area``), so by Little's law in its exact discrete form
sum_t q[t] = (sum of waits of the served) + (sum of waits of those who left,
arrival to leaving) + (sum over those still waiting of the steps they have
waited); :func:`~sim.episode.check_invariants` checks this, and that every
node's arrivals are its served + abandoned + still waiting, and the
conservation of vehicles (and with time bins the per-bin waits). The reward interval of the decision
at t covers the steps t..t+Delta-1 (``last_area`` / ``last_steps``), so the
intervals tile the horizon.

Layout. Every array has a leading batch axis b: the kernels advance B
independent episodes, each with its own passengers and state, and share
nothing between them, so a batch gives bit-identical results to running its
episodes one at a time. Passengers are stored in arrival order
(``ev_*[b, k]``); one who finds an idle vehicle leaves at once, the others join
their node's FCFS queue, a linked list through ``nxt`` (``head``, ``last``,
``qlen`` per node). Vehicles in transit sit in a ring buffer
``due[b, t mod R, j]`` with R a power of two above t_max, with a bit set per
slot of the nodes that receive vehicles then. Kernels are pure: arrays in,
arrays mutated, no I/O, no random numbers. :class:`BatchSim` is the Python
face of the kernels; what an episode reports and the checks of its state are
in :mod:`sim.episode`, and the layout of the state in :mod:`sim.state`.
"""

from __future__ import annotations

from operator import attrgetter

from sim.jit import borrow, numba
import numpy as np

from sim.arrivals import Arrivals, deadlines
from sim.episode import EpisodeResult, InvariantError, check_invariants, reached_bins, waits_by_bin  # noqa: F401
from sim.scenario import Scenario
from sim.state import (
    AB_KEEP, AB_LAST, AB_LEN, AB_NEXT, AB_NODE, AB_ON, AB_OWN, AB_WAIT, DEADLINE, GONE, TRIP, WHO, Net, allocate,
    ring_size, state_bytes,
)

_JIT = dict(cache=True, nogil=True, boundscheck=False)
# Helpers that take the state tuple are inlined into their callers, and the entry points
# (advance, load_episode, due_buckets, and the episode loops of sim.runner and sim.ppo.rollout)
# borrow the tuple first (sim.jit.borrow): every binding of an owned array costs two atomic
# reference-count updates, and the inlined helpers bind all of the state's arrays at every step.
_INLINE = dict(_JIT, inline="always")


class InvalidActionError(ValueError):
    """A rebalancing decision broke y_ij >= 0, y_ii = 0 or sum_j y_ij <= v_i (a policy bug)."""


# ------------------------------------------------------------------ step kernels
# Which nodes receive vehicles at a step is kept as a bit set per ring slot, so a step
# visits only those nodes; the lowest set bit is found with a de Bruijn sequence.
_DEBRUIJN = np.uint64(0x03F79D71B4CB0A89)
_DEBRUIJN_TABLE = np.zeros(64, np.int64)
for _i in range(64):
    _DEBRUIJN_TABLE[((1 << _i) * 0x03F79D71B4CB0A89 % (1 << 64)) >> 58] = _i
_ZERO = np.uint64(0)
_ONE = np.uint64(1)
_U = np.uintp
_SIXTY_THREE = np.uint64(63)
_FIFTY_EIGHT = np.uint64(58)


# The per-step code works on one episode's rows (v = st.v[b], ...) and keeps the
# running totals in local scalars: stores through the state arrays in the inner
# loop would serialise it. Indices are cast to unsigned (_U) so that numba does not
# emit its negative-index wraparound test on every access (a large share of a step's time here).
@numba.njit(**_INLINE)
def _next_due(bits, slot, word, m, clear):
    """Walk the nodes flagged in bits[slot], lowest first: (word, m) is the cursor, (-1, 0) to start.

    Returns (node, word, m), node -1 at the end. With ``clear`` each word is zeroed as the walk reaches it.
    """
    while m == 0:
        word += 1
        if word >= bits.shape[1]:
            return -1, word, m
        m = bits[slot, _U(word)]
        if clear:
            bits[slot, _U(word)] = _ZERO
    low = m & (~m + _ONE)
    return word * 64 + _DEBRUIJN_TABLE[(low * _DEBRUIJN) >> _FIFTY_EIGHT], word, m ^ low


@numba.njit(**_INLINE)
def _send(due, due_bits, in_transit, count, tt, mask, t, i, j, a):
    """a vehicles leave node i at step t for node j, where they arrive t_ij later."""
    _send_at(due, due_bits, in_transit, count, mask, t + tt[_U(i), _U(j)], i, j, a)


@numba.njit(**_INLINE)
def _send_at(due, due_bits, in_transit, count, mask, arrive, i, j, a):
    """a vehicles leave node i for node j, where they arrive at step ``arrive``."""
    ui, uj = _U(i), _U(j)
    slot = _U(arrive & mask)
    due[slot, uj] += a
    due_bits[slot, _U(j >> 6)] |= _ONE << (uj & _SIXTY_THREE)
    in_transit[uj] += a
    count[ui, uj] += a


@numba.njit(**_INLINE)
def _send_passenger(due, due_bits, in_transit, x_count, tt, mask, t, i, j, own, trip, k):
    """Passenger k leaves node i at step t for node j: t_ij later, or ``trip[k]`` later with ``own``."""
    ride = trip[_U(k)] if own else tt[_U(i), _U(j)]
    _send_at(due, due_bits, in_transit, x_count, mask, t + ride, i, j, 1)


@numba.njit(**_INLINE)
def _match(i, t, v, qlen, head, nxt, ev_time, ev_dest, due, due_bits, in_transit, x_count, tt, mask, gone, lazy,
           own, trip):
    """Match x_i = min(p_i, v_i) waiting passengers of node i at step t, oldest first: returns (x, waits).

    With ``lazy`` (patience or time bins) it skips those who left and flags the matched: ``gone`` = t + 1.
    With ``own`` passenger k rides ``trip[k]`` steps instead of t_ij.
    """
    ui = _U(i)
    x = min(qlen[ui], v[ui])
    q = head[ui]
    w = 0
    for _ in range(x):
        if lazy:  # p_i counts only those still waiting, so one of them follows the ones skipped
            while gone[_U(q)] < 0:
                q = nxt[_U(q)]
            gone[_U(q)] = t + 1
        uq = _U(q)
        w += t - ev_time[uq]
        _send_passenger(due, due_bits, in_transit, x_count, tt, mask, t, i, ev_dest[uq], own, trip, q)
        q = nxt[uq]
    head[ui] = q
    qlen[ui] -= x
    v[ui] -= x
    return x, w


@numba.njit(**_INLINE)
def _step(t, k, end, v, qlen, head, last, nxt, ev_node, ev_time, ev_dest, due, due_bits, in_transit, x_count,
          tt, mask, gone, lazy, own, trip):
    """Vehicle arrivals, passenger arrivals and matching of step t, k the next passenger to arrive.

    Returns (new k, arrived, matched, wait of the matched).
    """
    arrived = matched = wait = 0
    slot = _U(t & mask)
    word, m = -1, _ZERO
    while True:
        i, word, m = _next_due(due_bits, slot, word, m, True)
        if i < 0:
            break
        ui = _U(i)
        c = due[slot, ui]
        due[slot, ui] = 0
        in_transit[ui] -= c
        v[ui] += c
        if qlen[ui] > 0:
            x, w = _match(i, t, v, qlen, head, nxt, ev_time, ev_dest, due, due_bits, in_transit, x_count,
                          tt, mask, gone, lazy, own, trip)
            matched += x
            wait += w
    # Matching after each arrival equals matching once after all of them: FCFS, min(p, v).
    while k < end and ev_time[_U(k)] <= t:
        uk = _U(k)
        i = ev_node[uk]
        ui = _U(i)
        arrived += 1
        if v[ui] > 0 and qlen[ui] == 0:  # the usual case: a vehicle is idle here, leave at once (wait 0)
            _send_passenger(due, due_bits, in_transit, x_count, tt, mask, t, i, ev_dest[uk], own, trip, k)
            v[ui] -= 1
            matched += 1
            if lazy:
                gone[uk] = t + 1
        else:  # join the queue (after matching, v_i = 0 whenever p_i > 0)
            if qlen[ui] == 0:
                head[ui] = k
            else:
                nxt[_U(last[ui])] = k
            last[ui] = k
            qlen[ui] += 1
            if v[ui] > 0:
                x, w = _match(i, t, v, qlen, head, nxt, ev_time, ev_dest, due, due_bits, in_transit, x_count,
                              tt, mask, gone, lazy, own, trip)
                matched += x
                wait += w
        k += 1
    return k, arrived, matched, wait


@numba.njit(**_INLINE)
def _record_sample(st, net, b):
    ub = _U(b)
    k = st.t[ub] // net.interval
    if k < st.samples_p.shape[1]:
        st.samples_p[ub, _U(k)] = st.qlen[ub]
        st.samples_v[ub, _U(k)] = st.v[ub]


@numba.njit(**_INLINE)
def _run_interval(st, net, b):
    """Record q from the decision step on and advance to the next decision (or the horizon)."""
    # Two copies of the steps, compiled each for its case: without patience or time bins none of it is there.
    if st.ab_count[b, AB_LEN] > 0 or st.ab_count[b, AB_KEEP] > 0:
        _run_steps(st, net, b, True)
    else:
        _run_steps(st, net, b, False)


@numba.njit(**_INLINE)
def _run_steps(st, net, b, lazy):
    v, qlen, head, last, nxt = st.v[b], st.qlen[b], st.head[b], st.last[b], st.nxt[b]
    ev_node, ev_time, ev_dest = st.ev_node[b], st.ev_time[b], st.ev_dest[b]
    due, due_bits, in_transit, x_count = st.due[b], st.due_bits[b], st.in_transit[b], st.x_count[b]
    tt, mask = net.tt, net.mask
    k = st.ev_ptr[b]
    end = st.n_pass[b]
    waiting = st.waiting[b]
    served = wait = acc = 0
    wacc = 0.0
    ub = _U(b)
    gone = st.ab[b, GONE] if lazy else nxt  # without patience no flag is read or written
    own, trip = st.ab_count[ub, AB_OWN] > 0, st.ab[b, TRIP]
    ap, n_ab = st.ab_count[ub, AB_NEXT], st.ab_count[ub, AB_LEN]
    left = left_wait = 0
    weighted = net.qweight.shape[0] > 0
    t = t0 = st.t[b]
    next_decision = t0 - t0 % net.interval + net.interval
    while True:
        acc += waiting  # q[t], the post-matching queue of step t
        if weighted and waiting > 0:  # with nobody waiting every term is 0
            for i in range(qlen.shape[0]):
                wacc += net.qweight[i] * qlen[i]
        t += 1
        if t >= net.horizon:
            st.done[b] = True
            break
        # Patience runs out before the step's arrivals. A deadline lies after its passenger's arrival
        # step, so gone[k] == 0 means still waiting.
        while lazy and ap < n_ab and st.ab[ub, DEADLINE, _U(ap)] <= t:
            uk = _U(st.ab[ub, WHO, _U(ap)])
            ap += 1
            if gone[uk] == 0:
                gone[uk] = -(t + 1)
                o = ev_node[uk]
                qlen[_U(o)] -= 1
                st.ab_count[ub, _U(AB_NODE + o)] += 1
                waiting -= 1
                left += 1
                left_wait += t - ev_time[uk]
        k, arrived, matched, w = _step(t, k, end, v, qlen, head, last, nxt, ev_node, ev_time, ev_dest, due,
                                       due_bits, in_transit, x_count, tt, mask, gone, lazy, own, trip)
        waiting += arrived - matched
        served += matched
        wait += w
        if t == next_decision:
            break
    st.ev_ptr[b] = k
    st.waiting[b] = waiting
    st.served[b] += served
    st.wait_served[b] += wait
    st.t[b] = t
    st.area[b] += acc
    st.area_steps[b] += t - t0
    st.last_area[b] = acc
    st.last_steps[b] = t - t0
    st.warea[b] += wacc
    st.last_warea[b] = wacc
    if lazy:
        st.ab_count[ub, AB_NEXT] = ap
        st.ab_count[ub, AB_WAIT] += left_wait
        st.ab_count[ub, AB_LAST] = left
    if not st.done[b]:
        _record_sample(st, net, b)


@numba.njit(**_INLINE)
def check_action(st, b, y, out):
    """0 if y is a valid decision for episode b, else 1 + the first offending origin.

    ``out[i]`` receives sum_j max(y_ij, 0) over j != i (what origin i asks to send).
    """
    n = st.v.shape[1]
    ub = _U(b)
    code = 0
    for i in range(n):
        tot = 0
        neg = False
        for j in range(n):  # branch-free, so that it vectorises
            a = y[i, j]
            tot += max(a, 0)
            neg |= a < 0
        diag = y[i, i]
        tot -= max(diag, 0)
        out[i] = tot
        if code == 0 and (neg or diag != 0 or tot > st.v[ub, i]):
            code = i + 1
    return code


@numba.njit(**_INLINE)
def _as_moves(y, asked, moves):
    """The positive off-diagonal y_ij as moves (i, j, y_ij), row by row; returns their number."""
    n = y.shape[0]
    m = 0
    for i in range(n):
        if asked[i] == 0:
            continue
        for j in range(n):
            a = y[i, j]
            if a > 0 and i != j:
                moves[m, 0], moves[m, 1], moves[m, 2] = i, j, a
                m += 1
    return m


@numba.njit(**_INLINE)
def _dispatch(st, net, b, moves, m):
    """Send the empty vehicles of m moves (i, j, y_ij) from the decision step of episode b, in order.

    A move is cut to the idle vehicles left at its origin (the clip of
    :meth:`BatchSim.step`); an invalid one is skipped. EVMT adds up in move order.
    """
    n = st.v.shape[1]
    ub = _U(b)
    t = st.t[ub]
    v, due, due_bits, in_transit, y_count = st.v[ub], st.due[ub], st.due_bits[ub], st.in_transit[ub], st.y_count[ub]
    evmt, trips = 0.0, 0
    for r in range(m):
        i, j, a = moves[r, 0], moves[r, 1], moves[r, 2]
        if not (0 <= i < n and 0 <= j < n) or i == j or a <= 0:
            continue
        a = min(a, v[i])
        if a == 0:
            continue
        v[i] -= a
        _send(due, due_bits, in_transit, y_count, net.tt, net.mask, t, i, j, a)
        evmt += a * net.dist[i, j]
        trips += a
    st.last_evmt[ub] = evmt
    st.last_trips[ub] = trips
    st.evmt[ub] += evmt


@numba.njit(**_INLINE)
def moves_and_advance(st, net, b, moves, m, clip, asked):
    """:func:`advance` for episode b and a decision given as m moves ``(origin i, destination j, y_ij)``.

    The compiled policies produce moves rather than a dense y, so a decision
    costs O(moves), not O(n^2). Same checks and code; with ``clip`` the moves are
    served in order until each origin's idle vehicles run out. ``asked`` is scratch of length n.
    """
    n = st.v.shape[1]
    ub = _U(b)
    asked[:] = 0
    code = 0
    for r in range(m):
        i, j, a = moves[r, 0], moves[r, 1], moves[r, 2]
        if not (0 <= i < n and 0 <= j < n) or i == j or a < 0:
            if code == 0:
                code = (i if 0 <= i < n else 0) + 1
            continue
        asked[i] += a
    for i in range(n):
        if code == 0 and asked[i] > st.v[ub, i]:
            code = i + 1
    if code != 0 and not clip:
        return code
    _dispatch(st, net, b, moves, m)
    _run_interval(st, net, b)
    return code


@numba.njit(**_JIT)
def advance(st, net, y, clip, status):
    """Apply decision y[b] (y is (B, n, n)) to each unfinished episode b and run it to its next decision.

    ``status[b]`` receives check_action's code (0 for a finished episode); an invalid
    decision is not applied unless ``clip``.
    """
    st, net = borrow(st), borrow(net)
    n = st.v.shape[1]
    asked = np.empty(n, np.int64)
    moves = np.empty((n * n, 3), np.int64)
    for b in range(st.t.shape[0]):
        status[b] = 0 if st.done[b] else check_action(st, b, y[b], asked)
        if st.done[b] or (status[b] != 0 and not clip):
            continue
        _dispatch(st, net, b, moves, _as_moves(y[b], asked, moves))
        _run_interval(st, net, b)


@numba.njit(**_JIT)
def load_episode(st, net, b, time, origin, dest, v0, ab_time, ab_who, patient, keep, trip):
    """Put an episode's passengers (in arrival order) and initial fleet into slot b; run step 0.

    ``ab_time``/``ab_who``: the deadlines before T, ascending, and whose they are (empty: no patience).
    ``keep``: flag every passenger (``GONE``) even without deadlines (time bins).
    ``trip``: each passenger's own trip time in steps, or empty (they ride t_ij).
    """
    st, net = borrow(st), borrow(net)
    n = st.v.shape[1]
    N = time.shape[0]
    M = ab_time.shape[0]
    st.ev_node[b, :N] = origin
    st.ev_time[b, :N] = time
    st.ev_dest[b, :N] = dest
    st.ab[b, DEADLINE, :M] = ab_time
    st.ab[b, WHO, :M] = ab_who
    if M > 0 or keep:
        st.ab[b, GONE, :N] = 0
    st.ab_count[b] = 0
    st.ab_count[b, AB_LEN] = M
    st.ab_count[b, AB_ON] = patient
    st.ab_count[b, AB_KEEP] = keep
    own = trip.shape[0] > 0
    st.ab_count[b, AB_OWN] = own
    if own:
        st.ab[b, TRIP, :N] = trip
    for a in (st.qlen, st.head, st.last, st.in_transit):
        a[b] = 0
    st.v[b] = v0
    st.x_count[b] = 0
    st.y_count[b] = 0
    # Clear what the slot's previous episode left in the ring (the bits say where); the samples
    # need no clearing: only those of decisions reached are ever read.
    due, due_bits = st.due[b], st.due_bits[b]
    for slot in range(due_bits.shape[0]):
        for word in range(due_bits.shape[1]):
            if due_bits[slot, word] != 0:
                due_bits[slot, word] = 0
                for j in range(word * 64, min(word * 64 + 64, n)):
                    due[slot, j] = 0
    for c in (st.t, st.ev_ptr, st.waiting, st.served, st.wait_served, st.area, st.area_steps, st.last_area,
              st.last_steps, st.last_trips):
        c[b] = 0
    st.last_evmt[b] = 0.0
    st.evmt[b] = 0.0
    st.warea[b] = 0.0
    st.last_warea[b] = 0.0
    st.n_pass[b] = N
    st.done[b] = net.horizon <= 0
    if not st.done[b]:
        k, arrived, matched, w = _step(
            0, 0, N, st.v[b], st.qlen[b], st.head[b], st.last[b], st.nxt[b], st.ev_node[b], st.ev_time[b],
            st.ev_dest[b], st.due[b], st.due_bits[b], st.in_transit[b], st.x_count[b], net.tt, net.mask,
            st.ab[b, GONE], M > 0 or keep, own, st.ab[b, TRIP])
        st.ev_ptr[b] = k
        st.waiting[b] = arrived - matched
        st.served[b] = matched
        st.wait_served[b] = w
        _record_sample(st, net, b)


@numba.njit(**_JIT)
def due_buckets(st, net, k_intervals, out):
    """out[b, k, j]: vehicles reaching node j in steps t+k*Delta+1 .. t+(k+1)*Delta.

    Bucket 0 holds the vehicles that will be idle at j by the next decision.
    Slots beyond t_max are empty, so buckets past the ring are 0. Only the nodes
    flagged in each slot's bit set are read.
    """
    st, net = borrow(st), borrow(net)
    R = net.mask + 1
    for b in range(st.t.shape[0]):
        t = st.t[b]
        due, bits = st.due[b], st.due_bits[b]
        for k in range(k_intervals):
            out[b, k] = 0
            lo = k * net.interval + 1
            hi = min((k + 1) * net.interval, R - 1)
            for s in range(lo, hi + 1):
                slot = _U((t + s) & net.mask)
                word, m = -1, _ZERO
                while True:
                    j, word, m = _next_due(bits, slot, word, m, False)
                    if j < 0:
                        break
                    out[b, k, j] += due[slot, _U(j)]


# ------------------------------------------------------------------ Python face
_NO_TRIPS = np.zeros(0, np.int32)  # passengers ride t_ij


def default_capacity(expected_arrivals: float) -> int:
    """Passengers an episode's state has room for: the mean plus 6 standard deviations of the Poisson count."""
    return int(expected_arrivals + 6 * np.sqrt(expected_arrivals) + 16)


def episode_bytes(scenario: Scenario, horizon_s: int, interval_s: int) -> int:
    """The memory one episode of a :class:`BatchSim` takes (its state, and its drawn passengers: time, origin,
    destination and patience, 16 bytes each), for the stages' check against the machine's."""
    mu = scenario.expected_arrivals(horizon_s)
    ring = ring_size(scenario.max_travel_time)
    return state_bytes(1, scenario.n, ring, -(-horizon_s // interval_s), default_capacity(mu)) + int(16 * mu)


class BatchSim:
    """B independent episodes of one scenario, advanced decision by decision.

    ``load(b, arrivals)`` starts slot b (runs step 0 and stops at the first
    decision); ``step(y)`` applies the (B, n, n) decision and advances every
    unfinished episode to its next decision. ``p``, ``v``, ``t``, ``done`` and
    the ``last_*`` arrays describe the current decision state.
    """

    def __init__(self, scenario: Scenario, batch_size: int, horizon_s: int, interval_s: int, capacity: int = 0,
                 queue_weights: np.ndarray | None = None, max_trip_s: int = 0):
        if horizon_s < 1 or interval_s < 1:
            raise ValueError("horizon_s and interval_s must be >= 1")
        self.scenario = scenario
        self.n = scenario.n
        self.fleet = scenario.fleet
        self.horizon = int(horizon_s)
        self.interval = int(interval_s)
        self.decisions = -(-self.horizon // self.interval)
        ring = ring_size(max(scenario.max_travel_time, int(max_trip_s)))  # max_trip_s: own trip times to come
        self.net = Net(
            tt=np.ascontiguousarray(scenario.tt, dtype=np.int64),
            dist=np.ascontiguousarray(scenario.dist, dtype=np.float64),
            horizon=self.horizon, interval=self.interval, mask=ring - 1,
            qweight=np.zeros(0) if queue_weights is None else np.ascontiguousarray(queue_weights, np.float64),
        )
        if capacity <= 0:
            capacity = default_capacity(scenario.expected_arrivals(self.horizon))
        self.st = allocate(batch_size, self.n, ring, self.decisions, capacity)
        self.bin_starts = reached_bins(scenario, self.horizon)  # time bins: each passenger's wait is kept
        self.v0 = scenario.initial_vehicles()
        self._status = np.zeros(batch_size, np.int64)

    @property
    def batch_size(self) -> int:
        return self.st.t.shape[0]

    def _grow(self, need: int) -> None:
        cap = max(need, int(self.st.ev_time.shape[1] * 1.25))
        grown = {}
        for name in ("nxt", "ev_node", "ev_time", "ev_dest", "ab"):
            old = getattr(self.st, name)
            pad = [(0, 0)] * (old.ndim - 1) + [(0, cap - old.shape[-1])]
            grown[name] = np.pad(old, pad)  # zeros in the new columns
        self.st = self.st._replace(**grown)

    def load(self, b: int, arrivals: Arrivals) -> None:
        if arrivals.count > self.st.ev_time.shape[1]:
            self._grow(arrivals.count)
        if arrivals.count and (arrivals.time.min() < 0 or arrivals.time.max() >= self.horizon):
            raise ValueError("arrival steps must lie in [0, horizon)")
        ab_time, ab_who = deadlines(arrivals, self.horizon)
        load_episode(self.st, self.net, b, arrivals.time, arrivals.origin, arrivals.dest, self.v0, ab_time, ab_who,
                     arrivals.patience is not None, self.bin_starts is not None, self._trip_times(arrivals))

    def _trip_times(self, arrivals: Arrivals) -> np.ndarray:
        """The passengers' own trip times (int32 steps, each in 1 .. R - 1), or an empty array."""
        trip = arrivals.trip_time
        if trip is None:
            return _NO_TRIPS
        trip = np.ascontiguousarray(trip, dtype=np.int64)
        if trip.shape != arrivals.time.shape:
            raise ValueError("trip_time must be one number per passenger")
        if trip.size and (trip.min() < 1 or trip.max() > self.net.mask):
            raise ValueError(f"trip times must lie in [1, {self.net.mask}] steps (the ring of this batch; "
                             f"build it with max_trip_s >= {int(trip.max())})")
        return trip.astype(np.int32)

    def reset(self, arrivals: list[Arrivals]) -> None:
        if len(arrivals) != self.batch_size:
            raise ValueError(f"expected {self.batch_size} episodes, got {len(arrivals)}")
        for b, a in enumerate(arrivals):
            self.load(b, a)

    # The decision state is the kernels' own arrays, not copies: a caller that keeps one copies it.
    t = property(attrgetter("st.t"))
    done = property(attrgetter("st.done"))
    p = property(attrgetter("st.qlen"), doc="(B, n) passengers waiting after matching.")
    v = property(attrgetter("st.v"), doc="(B, n) idle vehicles after matching (the spare of each node).")
    in_transit = property(attrgetter("st.in_transit"))
    last_evmt = property(attrgetter("st.last_evmt"))

    def due(self, k_intervals: int) -> np.ndarray:
        out = np.zeros((self.batch_size, k_intervals, self.n), np.int64)
        due_buckets(self.st, self.net, k_intervals, out)
        return out

    @property
    def last_queue_mean(self) -> np.ndarray:
        """Mean of sum_i p_i over the steps of the last interval."""
        return self.st.last_area / np.maximum(self.st.last_steps, 1)

    @property
    def last_abandoned(self) -> np.ndarray:
        """(B,) passengers who left unserved in the last interval (0 without patience)."""
        return self.st.ab_count[:, AB_LAST]

    @property
    def last_weighted_queue_mean(self) -> np.ndarray:
        """Mean of sum_i w_i p_i over the steps of the last interval (0 without queue weights)."""
        return self.st.last_warea / np.maximum(self.st.last_steps, 1)

    def step(self, y: np.ndarray, clip: bool = False) -> None:
        """Apply decisions y (B, n, n) and advance to the next decision.

        With ``clip=False`` an invalid decision raises :class:`InvalidActionError`
        (before anything is applied to that episode). With ``clip=True`` it is
        repaired: negative entries and the diagonal count as 0 and each origin's
        destinations are served in column order until its idle vehicles run out.
        """
        y = np.ascontiguousarray(y, dtype=np.int64)
        if y.shape != (self.batch_size, self.n, self.n):
            raise ValueError(f"y must have shape {(self.batch_size, self.n, self.n)}, got {y.shape}")
        advance(self.st, self.net, y, clip, self._status)
        if not clip and self._status.any():
            b = int(np.flatnonzero(self._status)[0])
            i = int(self._status[b]) - 1
            raise InvalidActionError(
                f"episode {b}, t={int(self.st.t[b])}: y from node {i} is invalid "
                f"(row {y[b, i].tolist()}, idle v_i = {int(self.st.v[b, i])})"
            )

    def result(self, b: int) -> EpisodeResult:
        st = self.st
        k = self.decisions if st.done[b] else int(st.t[b] // self.interval) + 1
        return EpisodeResult(
            arrivals=int(st.ev_ptr[b]), served=int(st.served[b]), waiting_at_end=int(st.waiting[b]),
            total_wait_s=int(st.area[b]), served_wait_s=int(st.wait_served[b]),
            rebalance_trips=int(st.y_count[b].sum()), evmt_miles=float((st.y_count[b] * self.net.dist).sum()),
            occupied_miles=float((st.x_count[b] * self.net.dist).sum()), decisions=k,
            weighted_wait_s=float(st.warea[b]),
            samples_p=st.samples_p[b, :k].copy(), samples_v=st.samples_v[b, :k].copy(),
            abandoned=int(st.ab_count[b, AB_NODE:].sum()), abandoned_wait_s=int(st.ab_count[b, AB_WAIT]),
            abandoned_by_zone=st.ab_count[b, AB_NODE:].copy(), patience=bool(st.ab_count[b, AB_ON]),
            **({} if self.bin_starts is None else waits_by_bin(st, b, self.bin_starts, self.horizon)),
        )

    def check_invariants(self, b: int) -> None:
        check_invariants(self.st, self.net, b, self.fleet)
