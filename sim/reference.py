"""A plain pure-Python, per-second implementation of the same dynamics as :mod:`sim.core`.

It exists to check the compiled core (same passengers, same policy: identical
results, tested) and as the benchmark's reference. It is written the obvious
way: a deque of (arrival step, destination) per node, a dict of the vehicles
due at each future step, and every second a pass over the nodes.
"""

from __future__ import annotations

from collections import deque

from sim.arrivals import Arrivals
from sim.scenario import Scenario


def run_reference(scenario: Scenario, arrivals: Arrivals, decide, horizon_s: int, interval_s: int) -> dict:
    """Run one episode; ``decide(t, p, v)`` returns y as a list of lists (or an (n, n) array).

    p and v are lists: passengers waiting and idle vehicles after matching.
    Returns the same scalars as :class:`sim.core.EpisodeResult` (waits in seconds).
    """
    n = scenario.n
    tt = scenario.tt.tolist()
    dist = scenario.dist.tolist()
    v = scenario.initial_vehicles().tolist()
    queues = [deque() for _ in range(n)]
    due: dict[int, list[int]] = {}
    times = arrivals.time.tolist()
    origins = arrivals.origin.tolist()
    dests = arrivals.dest.tolist()
    nxt = 0
    served = served_wait = queue_area = trips = 0
    evmt = occupied = 0.0

    for t in range(horizon_s):
        arriving = due.pop(t, None)
        if arriving is not None:
            for j in range(n):
                v[j] += arriving[j]
        while nxt < len(times) and times[nxt] == t:
            queues[origins[nxt]].append((t, dests[nxt]))
            nxt += 1
        for i in range(n):
            q = queues[i]
            while q and v[i] > 0:
                arrived, j = q.popleft()
                v[i] -= 1
                served += 1
                served_wait += t - arrived
                occupied += dist[i][j]
                due.setdefault(t + tt[i][j], [0] * n)[j] += 1
        if t % interval_s == 0:
            y = decide(t, [len(q) for q in queues], list(v))
            for i in range(n):
                row = y[i]
                if sum(row) > v[i] or min(row) < 0 or row[i] != 0:
                    raise ValueError(f"invalid decision at t={t} from node {i}")
                for j in range(n):
                    if row[j]:
                        v[i] -= row[j]
                        trips += row[j]
                        evmt += row[j] * dist[i][j]
                        due.setdefault(t + tt[i][j], [0] * n)[j] += row[j]
        queue_area += sum(len(q) for q in queues)

    waiting = sum(len(q) for q in queues)
    return {
        "arrivals": nxt, "served": served, "waiting_at_end": waiting, "total_wait_s": queue_area,
        "served_wait_s": served_wait, "rebalance_trips": trips, "evmt_miles": evmt, "occupied_miles": occupied,
        "idle_at_end": sum(v), "in_transit_at_end": sum(sum(c) for c in due.values()),
    }


def maxweight_reference(neighbors) -> callable:
    """Pure-Python MaxWeight with the rules of :mod:`sim.policies.maxweight`, for ``run_reference``."""
    nbr = [list(map(int, row)) for row in neighbors]

    def decide(t, p, v):
        n = len(p)
        spare, need = list(v), list(p)
        skipped = [False] * n
        y = [[0] * n for _ in range(n)]
        while True:
            i, most = -1, 0
            for a in range(n):
                if not skipped[a] and need[a] > most:
                    i, most = a, need[a]
            if i < 0:
                return y
            j, best = -1, 0
            for cand in nbr[i]:
                if spare[cand] > best:
                    j, best = cand, spare[cand]
            if j < 0:
                skipped[i] = True
                continue
            y[j][i] += 1
            spare[j] -= 1
            need[i] -= 1

    return decide
