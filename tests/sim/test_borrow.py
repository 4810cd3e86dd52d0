"""sim.jit.borrow: the compiled kernels see the state's arrays without reference counting them, and the
arrays' owners come out of every call as they went in."""

from __future__ import annotations

import sys

import numpy as np

from sim.arrivals import episode_seed_sequence, sample_episode
from sim.core import BatchSim
from sim.jit import borrow, numba
from sim.policies.maxweight import MaxWeight
from sim.runner import _run_compiled, run_compiled
from tests import params as P
from tests.scenarios import random_scenario


@numba.njit
def _write_through(tup):
    a, b, k = borrow(tup)
    a[0] += k
    b[1, 2] = a[0] * 2.0
    return a[0] + b.sum()


def test_a_borrowed_tuple_is_the_same_arrays_and_scalars():
    a, b = np.arange(3), np.zeros((2, 3))
    assert _write_through((a, b, 5)) == 5 + 10.0
    assert a.tolist() == [5, 1, 2] and b[1, 2] == 10.0  # the writes reached the caller's arrays


def _loaded(batch: int = 3) -> tuple[BatchSim, MaxWeight]:
    sc = random_scenario(3, n=5, fleet=40)
    sim = BatchSim(sc, batch, horizon_s=2_000, interval_s=100)
    sim.reset([sample_episode(sc.lam, 2_000, episode_seed_sequence(7, e)) for e in range(batch)])
    return sim, MaxWeight(sc, P.policy_config(neighbors=4))


def test_the_state_arrays_owners_are_unchanged_by_compiled_runs():
    """An unbalanced decrement would free an array's owner early: its Python reference count would fall."""
    sim, mw = _loaded()
    arrays = [a for a in (*sim.st, *sim.net) if isinstance(a, np.ndarray)]
    before = [sys.getrefcount(a) for a in arrays]
    for _ in range(3):
        sim.reset([sample_episode(sim.scenario.lam, 2_000, episode_seed_sequence(7, e)) for e in range(3)])
        run_compiled(sim, mw)
        sim.due(2)
        sim.step(np.zeros((3, sim.n, sim.n), np.int64))  # finished episodes: nothing to apply
    after = [sys.getrefcount(a) for a in arrays]
    assert after == before
    assert all(sim.done)


def test_no_reference_counting_of_the_state_in_the_compiled_episode_loop():
    """The optimised code of the kernel loop calls NRT_incref/NRT_decref on none of the state's arrays
    (numba names them %arg.st.<i>): without ``borrow`` every helper it inlines counts all of them again, at
    every step."""
    sim, mw = _loaded(1)
    fresh = numba.njit(nogil=True)(_run_compiled.py_func)  # numba shows no code it loaded from its cache
    kparams, nbr, dist = (np.require(a, t, ("C", "W")) for a, t in (
        (mw.kernel_params(), np.float64), (mw.nbr, np.int64), (sim.net.dist, np.float64)))
    fresh(sim.st, sim.net, mw.kernel, nbr, dist, kparams, False, np.zeros(1, np.int64), int(sim.fleet))
    assert all(sim.done)
    ir = fresh.inspect_llvm(fresh.signatures[0])
    body = ir.split("\ndefine ")[1]  # the kernel itself, before its Python wrapper
    assert "%arg.st." in body  # the naming the check below relies on
    counted = [line for line in body.splitlines() if "@NRT_incref" in line or "@NRT_decref" in line]
    assert counted, "expected the local arrays' counting"
    assert not [line for line in counted if "%arg.st." in line or "%arg.net." in line]
