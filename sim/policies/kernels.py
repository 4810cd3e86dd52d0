"""What a compiled policy is: its kernel's signature, and the pieces the queue-serving kernels share.

A policy that decides in compiled code sets ``kernel`` to a numba ``cfunc`` of :data:`KERNEL_SIG`
(:func:`compiled`), so :func:`sim.runner.run_episodes` runs whole episodes without returning to Python.
Every kernel has the same signature, so the runner's loop is compiled (and cached) once for all of them
and calls the policy's kernel through its address:

    kernel(need, spare, nbr, dist, kparams, moves, scratch) -> rows written to moves

``need`` (n,): passengers still waiting, ``spare`` (n,): idle vehicles, both scratch copies the kernel
may consume; ``nbr`` (n, k): Neighbor(i) nearest first; ``dist`` (n, n): d_ij in miles; ``kparams``: the
policy's float parameters (``Policy.kernel_params``); ``moves``: room for max(sum spare, n k) rows of
(origin, destination, vehicles); ``scratch`` (2, k) int64. The decision is the moves' first rows.
"""

from __future__ import annotations

import numpy as np
from numba import types

from sim.jit import numba

_I1, _I2, _F1, _F2 = types.int64[::1], types.int64[:, ::1], types.float64[::1], types.float64[:, ::1]
#: The signature of every compiled policy's kernel (see the module docstring).
KERNEL_SIG = types.int64(_I1, _I1, _I2, _F2, _F1, _I2, _I2)


def compiled(kernel):
    """The policy kernel ``kernel`` (a Python function of the module docstring's signature) as a cached cfunc."""
    return numba.cfunc(KERNEL_SIG, cache=True)(kernel)

_U = np.uintp  # unsigned indices: numba then skips its negative-index test


@numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")
def longest_queue(need) -> int:
    """Index of the longest remaining passenger queue (lowest index on ties), or -1 if none waits."""
    i = -1
    most = 0
    for a in range(need.shape[0]):
        if need[a] > most:
            most = need[a]
            i = a
    return i


@numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")
def send_one(moves, m, origin, dest, need, spare) -> int:
    """Send one vehicle origin -> dest: append (or extend) the move row, update need and spare; return the row count.

    The callers name the needy node i and the neighbour it pulls from j, as the paper's
    MaxWeight and BackPressure do (j* in Neighbor(i)), so they call ``send_one(moves, m, j, i, ...)``.
    """
    m = append_move(moves, m, origin, dest)
    spare[_U(origin)] -= 1
    need[_U(dest)] -= 1
    return m


@numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")
def append_move(moves, m, origin, dest) -> int:
    """Record one vehicle origin -> dest (extending the last row if same pair); return the row count."""
    if m > 0 and moves[m - 1, 0] == origin and moves[m - 1, 1] == dest:
        moves[m - 1, 2] += 1
    else:
        moves[m, 0] = origin
        moves[m, 1] = dest
        moves[m, 2] = 1
        m += 1
    return m
