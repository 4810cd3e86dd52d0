"""What an episode of :mod:`sim.core` reports, and the checks of its state (conservation, Little's law).

Kept apart from the kernels; :mod:`sim.core` re-exports both names. The
checks read the state arrays of :class:`sim.state.Batch` and need no numba.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.state import AB_KEEP, AB_LEN, AB_NEXT, AB_NODE, AB_WAIT, DEADLINE, GONE


@dataclass(frozen=True)
class EpisodeResult:
    """What one episode reports (waits in seconds unless the name says otherwise)."""

    arrivals: int
    served: int
    waiting_at_end: int
    # every passenger's wait: served (arrival to matching) + abandoned (arrival to leaving) + still waiting (to T)
    total_wait_s: int
    served_wait_s: int
    rebalance_trips: int
    evmt_miles: float
    occupied_miles: float
    decisions: int
    weighted_wait_s: float  # sum over steps of sum_i w_i q_i (0 unless the sim keeps queue weights)
    samples_p: np.ndarray  # (decisions, n) p_i at each decision
    samples_v: np.ndarray  # (decisions, n) v_i at each decision
    # Patience (``sim.patience_s``); all 0 / False without it.
    abandoned: int = 0  # passengers who left unserved when their patience ran out
    abandoned_wait_s: int = 0  # their waits, arrival to leaving (included in total_wait_s)
    abandoned_by_zone: np.ndarray | None = None  # (n,) of them per origin zone
    patience: bool = False  # the passengers had a patience: scalars() then reports abandonment
    # Time bins (None with one bin): per bin of arrival, for the bins the horizon reaches.
    arrivals_by_bin: np.ndarray | None = None  # (B,) passengers who arrived in bin b
    wait_by_bin_s: np.ndarray | None = None  # (B,) their total wait as total_wait_s counts it (to T if waiting)

    @property
    def avg_wait_min(self) -> float:
        """Total wait over all arrivals (the paper's 'cost of waiting' / passengers)."""
        return self.total_wait_s / self.arrivals / 60.0 if self.arrivals else 0.0

    @property
    def avg_wait_by_bin_min(self) -> np.ndarray | None:
        """(B,) the average wait of the passengers who arrived in each bin (0 for a bin without any)."""
        if self.wait_by_bin_s is None:
            return None
        return self.wait_by_bin_s / np.maximum(self.arrivals_by_bin, 1) / 60.0

    @property
    def total_wait_min(self) -> float:
        return self.total_wait_s / 60.0

    @property
    def avg_evmt_per_trip(self) -> float:
        return self.evmt_miles / self.rebalance_trips if self.rebalance_trips else 0.0

    @property
    def abandon_rate(self) -> float:
        """The share of arrivals who left unserved."""
        return self.abandoned / self.arrivals if self.arrivals else 0.0

    def scalars(self) -> dict[str, float | int]:
        out = {
            "arrivals": self.arrivals, "served": self.served, "waiting_at_end": self.waiting_at_end,
            "avg_wait_min": self.avg_wait_min, "total_wait_min": self.total_wait_min,
            "rebalance_trips": self.rebalance_trips, "evmt_miles": self.evmt_miles,
            "avg_evmt_per_trip": self.avg_evmt_per_trip, "occupied_miles": self.occupied_miles,
            "avg_wait_served_min": self.served_wait_s / self.served / 60.0 if self.served else 0.0,
        }
        if self.patience:  # only then: a run without patience reports no abandonment keys at all
            out["abandoned"] = self.abandoned
            out["abandon_rate"] = self.abandon_rate
        return out


def passenger_waits(st, b: int) -> np.ndarray:
    """(arrived,) each arrived passenger's wait so far in episode b: the step it stopped waiting at (its
    GONE flag, matched or left; still waiting: the steps recorded) minus its arrival. Valid where the
    episode keeps the flags (patience or time bins)."""

    arrived = int(st.ev_ptr[b])
    gone = st.ab[b, GONE, :arrived].astype(np.int64)
    last = np.where(gone == 0, st.area_steps[b], np.abs(gone) - 1)
    return last - st.ev_time[b, :arrived]


def reached_bins(scenario, horizon: int) -> np.ndarray | None:
    """The steps at which the time bins an episode of ``horizon`` steps reaches start; None with one bin."""
    starts = scenario.bin_offsets_s
    return starts[starts < horizon] if scenario.n_bins > 1 else None


def waits_by_bin(st, b: int, bin_starts: np.ndarray, horizon: int) -> dict:
    """``arrivals_by_bin`` and ``wait_by_bin_s`` of episode b: per bin (starting at the steps
    ``bin_starts``), the passengers who arrived in it and the sum of their waits."""
    time = st.ev_time[b, : int(st.ev_ptr[b])]
    cut = np.searchsorted(time, np.append(bin_starts, horizon), side="left")  # passengers sorted by arrival
    total = np.concatenate([[0], np.cumsum(passenger_waits(st, b))])
    return {"arrivals_by_bin": np.diff(cut), "wait_by_bin_s": total[cut[1:]] - total[cut[:-1]]}


class InvariantError(AssertionError):
    """The simulator broke conservation or Little's law (a bug in the core)."""


def check_invariants(st, net, b: int, fleet: int) -> None:
    """Conservation of vehicles and passengers, the ring, and Little's law, for episode b.

    ``st``/``net``: the :class:`sim.state.Batch` and :class:`sim.state.Net` of a batch.
    """
    def fail(msg: str) -> None:
        raise InvariantError(f"episode slot {b}, t={int(st.t[b])}: {msg}")

    v, transit = st.v[b], st.in_transit[b]
    if (v < 0).any() or (transit < 0).any():
        fail("negative vehicle count")
    if int(v.sum() + transit.sum()) != fleet:
        fail(f"vehicles not conserved: {int(v.sum())} idle + {int(transit.sum())} in transit != {fleet}")
    if not np.array_equal(st.due[b].sum(axis=0, dtype=np.int64), transit):
        fail("vehicles due in the ring differ from the in-transit counts")
    p = st.qlen[b]
    n = len(p)
    if (p < 0).any():
        fail("negative queue length")
    if ((p > 0) & (v > 0)).any():
        fail("a node has both waiting passengers and idle vehicles after matching")
    arrived = int(st.ev_ptr[b])
    counts = st.ab_count[b]
    left = counts[AB_NODE:]
    lazy = int(counts[AB_LEN]) > 0
    flagged = lazy or bool(counts[AB_KEEP])  # the GONE row holds each passenger's state (patience, time bins)
    if (left < 0).any() or (left.any() and not lazy):
        fail("passengers abandoned without a deadline")
    if arrived != int(st.served[b]) + int(left.sum()) + int(st.waiting[b]) or int(p.sum()) != int(st.waiting[b]):
        fail("passengers not conserved: arrived != served + abandoned + waiting")
    # ... and node by node: the arrivals at i are its matched trips, those who left it, and its queue.
    at = np.bincount(st.ev_node[b, :arrived], minlength=n)
    if not np.array_equal(at, st.x_count[b].sum(axis=1) + left + p):
        fail("passengers not conserved at a node: arrived != served + abandoned + waiting")
    if int(st.x_count[b].sum()) != int(st.served[b]):
        fail("matched trips != served passengers")
    if np.diag(st.x_count[b]).any() or np.diag(st.y_count[b]).any():
        fail("a trip from a node to itself")
    if st.done[b] and arrived != int(st.n_pass[b]):
        fail("episode ended before every passenger arrived")
    if flagged:
        gone = st.ab[b, GONE, :arrived]
        if int((gone < 0).sum()) != int(left.sum()) or int((gone > 0).sum()) != int(st.served[b]):
            fail("the matched / abandoned flags disagree with the counts")
        if (np.abs(gone.astype(np.int64)) > int(st.area_steps[b]) + 1).any():
            fail("a passenger flagged as matched or gone after the current step")
    if lazy:
        ptr, end = int(counts[AB_NEXT]), int(counts[AB_LEN])
        if ptr > end or (ptr < end and int(st.ab[b, DEADLINE, ptr]) <= int(st.t[b])):
            fail("a deadline that has come was not processed")
    # Walk each queue head to last: in FCFS order, of its node, p_i still waiting (and, with patience,
    # some who left, skipped by the matching).
    steps = int(st.area_steps[b])
    still = 0
    for i in range(n):
        if not p[i]:
            continue
        q, prev, count = int(st.head[b, i]), -1, 0
        for _ in range(arrived):
            if not 0 <= q < arrived or st.ev_node[b, q] != i or q <= prev:
                fail(f"queue of node {i} is corrupt")
            state = int(st.ab[b, GONE, q]) if flagged else 0
            if state > 0:
                fail(f"queue of node {i} holds a matched passenger")
            if state == 0:
                count += 1
                still += steps - int(st.ev_time[b, q])  # Little's law: time waited so far
            prev = q
            if q == int(st.last[b, i]):
                break
            q = int(st.nxt[b, q])
        if prev != st.last[b, i] or count != p[i]:
            fail(f"queue of node {i} does not end at its last passenger, or does not hold p_i of them")
    # Little's law, exactly: sum_t q[t] = waits of the served + of those who left + time waited so far by the rest.
    served_w, left_w = int(st.wait_served[b]), int(counts[AB_WAIT])
    if int(st.area[b]) != served_w + left_w + still:
        fail(f"Little's law: queue area {int(st.area[b])} != waits {served_w} + abandoned {left_w} + {still}")
    if flagged:  # the passengers' own waits (with time bins: per bin of arrival) add up to the same
        waits = passenger_waits(st, b)
        if (waits < 0).any() or int(waits.sum()) != int(st.area[b]):
            fail(f"the passengers' waits add up to {int(waits.sum())}, not the queue area {int(st.area[b])}")
    evmt = float((st.y_count[b] * net.dist).sum())
    if not np.isclose(evmt, float(st.evmt[b]), rtol=1e-9, atol=1e-9):
        fail(f"EVMT {float(st.evmt[b])} != sum of rebalancing trips x d_ij {evmt}")
