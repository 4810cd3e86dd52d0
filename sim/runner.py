"""Run whole episodes of a policy on the batched core.

:func:`run_episodes` runs a batch of episodes (given their passengers) under a
policy and returns one :class:`~sim.core.EpisodeResult` each, after checking
the core's invariants. A policy with a compiled kernel (``Policy.kernel``,
:mod:`sim.policies.kernels`) runs entirely in compiled code (:func:`run_compiled`); a
policy that plays whole batches itself (``Policy.play``, PPO's compiled actor) does so;
any other policy, e.g. CostSensitive, is asked for each decision through
``decide_batch``. Both paths produce identical results for the kernel policies
(tested).
"""

from __future__ import annotations

import numpy as np

from sim.arrivals import Arrivals
from sim.core import BatchSim, EpisodeResult, InvalidActionError, moves_and_advance
from sim.jit import borrow, numba
from sim.policies.base import DecisionBatch, Policy


@numba.njit(cache=True, nogil=True)
def _run_compiled(st, net, kernel, nbr, dist, kparams, clip, status, fleet):
    """Run every episode of the batch to its horizon under the policy kernel ``kernel``."""
    st, net = borrow(st), borrow(net)
    B, n = st.v.shape
    k = nbr.shape[1]
    need = np.empty(n, np.int64)  # scratch: the kernels consume their copies of p and v
    spare = np.empty(n, np.int64)
    asked = np.zeros(n, np.int64)
    scratch = np.empty((2, k), np.int64)
    moves = np.zeros((max(fleet, n * k) + 1, 3), np.int64)
    for b in range(B):
        status[b] = 0
        qlen, v = st.qlen[b], st.v[b]
        while not st.done[b]:
            for i in range(n):
                need[i] = qlen[i]
                spare[i] = v[i]
            m = kernel(need, spare, nbr, dist, kparams, moves, scratch)
            s = moves_and_advance(st, net, b, moves, m, clip, asked)
            if s != 0 and not clip:
                status[b] = s
                break


def run_compiled(sim: BatchSim, policy: Policy, clip: bool = False) -> None:
    status = np.zeros(sim.batch_size, np.int64)
    # The kernel signature's arrays are C-ordered and writable (the scenario's are read-only).
    kparams, nbr, dist = (np.require(a, dtype, ("C", "W")) for a, dtype in (
        (policy.kernel_params(), np.float64), (policy.nbr, np.int64), (sim.net.dist, np.float64)))
    _run_compiled(sim.st, sim.net, policy.kernel, nbr, dist, kparams, clip, status, int(sim.fleet))
    if status.any():
        b = int(np.flatnonzero(status)[0])
        raise InvalidActionError(f"{policy.name}: invalid decision in episode {b} from node {int(status[b]) - 1}")


def decision_batch(sim: BatchSim, due_intervals: int) -> DecisionBatch:
    return DecisionBatch(
        t=sim.t.copy(), p=sim.p, v=sim.v.copy(), in_transit=sim.in_transit.copy(),
        due=sim.due(due_intervals), fleet=sim.fleet, active=~sim.done,
    )


def run_python(sim: BatchSim, policy: Policy, due_intervals: int = 3, clip: bool = False) -> None:
    due_intervals = max(due_intervals, int(policy.due_intervals))
    while not sim.done.all():
        y = policy.decide_batch(decision_batch(sim, due_intervals))
        sim.step(y, clip=clip)


def run_episodes(
    scenario, policy: Policy, arrivals: list[Arrivals], horizon_s: int, interval_s: int,
    due_intervals: int = 3, compiled: bool = True, clip: bool = False, check: bool = True,
    queue_weights: np.ndarray | None = None,
) -> list[EpisodeResult]:
    """Run one episode per entry of ``arrivals`` (as one batch) and return their results.

    With ``queue_weights`` the results also carry the weighted queue area (``weighted_wait_s``).
    """
    trips = [int(a.trip_time.max()) for a in arrivals if a.trip_time is not None and a.count]
    sim = BatchSim(scenario, len(arrivals), horizon_s, interval_s,
                   capacity=max([a.count for a in arrivals] + [1]), queue_weights=queue_weights,
                   max_trip_s=max(trips + [0]))
    sim.reset(arrivals)
    if compiled and policy.kernel is not None:
        run_compiled(sim, policy, clip=clip)
    elif not (compiled and policy.play(sim, clip)):
        run_python(sim, policy, due_intervals, clip=clip)
    if check:
        for b in range(sim.batch_size):
            sim.check_invariants(b)
    return [sim.result(b) for b in range(sim.batch_size)]
