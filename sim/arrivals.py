"""Passenger arrivals of one episode, and the seeds episodes are drawn from.

Randomness: episode ``e`` of a run seeded ``s`` uses the
``numpy.random.SeedSequence(s, spawn_key=(e,))`` (the e-th child of
``SeedSequence(s)``). :func:`episode_streams` splits it into named streams, and
passenger arrivals use the ``arrivals`` stream alone. Arrivals therefore depend
only on the seed, the rates and the horizon, never on the fleet or the policy:
every policy sees the same passengers on the same seed (common random numbers).

The law is exactly the paper's: b_ij[t] ~ Poisson(lambda_ij), independent over
pairs (i, j) and steps t = 0..T-1. Instead of T * n^2 Poisson draws we use Poisson
splitting: the network's count in second t is b[t] ~ Poisson(Lambda), Lambda =
sum lambda_ij (one draw per second, by inverse transform), and each of those
passengers independently gets the pair (i, j) with probability lambda_ij / Lambda
(alias method, one draw per passenger); that makes the b_ij[t] independent
Poisson(lambda_ij). Passengers of the same second queue in the order drawn,
which is a uniformly random order of simultaneous arrivals. About 36k + 46k
raw 64-bit draws per 10-hour episode of the paper's 20 zones instead of 14M Poisson draws.

Time bins (a demand model with several bins, :mod:`sim.scenario`). The rates are
piecewise constant: lambda_ij(b) in the steps of bin b (episode step 0 is the first
bin's start). The process is then a non-homogeneous Poisson process drawn exactly,
bin by bin, with the same two draws: the T per-second uniforms come first, as
with one bin, and second t of bin b is inverted through the CDF of Poisson(Lambda_b),
Lambda_b = sum lambda_ij(b); then one uniform per passenger, in arrival order, and
a passenger of bin b gets the pair (i, j) with probability lambda_ij(b) / Lambda_b
(bin b's alias table). A bin whose rates are all 0 has Lambda_b = 0, its CDF is
[1], and nobody arrives in it. With one bin this is the same code and the same
draws, bit for bit. The arguments named ``demand`` below take an (n, n) rate
matrix (one bin) or anything with ``rates``, ``bin_offsets_s``, ``span_s`` and
``bins`` (a :class:`~sim.scenario.Scenario` or a
:class:`~common.contracts.demand_model.DemandModel`); a horizon beyond the bins' span is a
:class:`~common.errors.UserError`.

Patience (``sim.patience_s``, optional). With a mean patience P the k-th
passenger in arrival order gets an exponential patience tau_k of mean P
seconds (what :mod:`sim.core` does with it is in its docstring). The draws
come from a stream of their own, :func:`patience_rng`, derived from the
episode's SeedSequence without spawning from it: the passengers themselves
(times, origins, destinations) are bit-identical with and without patience,
and every policy sees the same patience for the same passenger. Without
patience nothing is drawn and ``Arrivals.patience`` is None.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

from sim.jit import numba
import numpy as np

STREAMS = ("arrivals", "policy")
# The spawn-key word of the patience stream: a fixed word far above the child indices 0, 1, ... that
# SeedSequence.spawn hands out, so it never coincides with a spawned stream (the ASCII of "pati").
PATIENCE_KEY = 0x70617469


def episode_seed_sequence(seed: int, episode: int) -> np.random.SeedSequence:
    """The SeedSequence of episode ``episode`` of a run seeded ``seed``."""
    return np.random.SeedSequence(seed, spawn_key=(episode,))


def episode_streams(ss: np.random.SeedSequence) -> dict[str, np.random.Generator]:
    """One independent Generator per stream name in :data:`STREAMS`."""
    return {name: np.random.default_rng(child) for name, child in zip(STREAMS, ss.spawn(len(STREAMS)))}


def patience_rng(ss: np.random.SeedSequence) -> np.random.Generator:
    """The patience stream of the episode ``ss``: its own child (key :data:`PATIENCE_KEY`), ``ss`` untouched."""
    child = np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, PATIENCE_KEY), pool_size=ss.pool_size)
    return np.random.default_rng(child)


class Arrivals(NamedTuple):
    """Passengers of one episode in arrival order (by step; ties in draw order)."""

    time: np.ndarray  # (N,) int32, step at which the passenger joins the queue
    origin: np.ndarray  # (N,) int32
    dest: np.ndarray  # (N,) int32
    patience: np.ndarray | None = None  # (N,) float64 seconds the passenger waits at most; None: forever
    trip_time: np.ndarray | None = None  # (N,) int steps the passenger rides (recorded); None: t_ij

    @property
    def count(self) -> int:
        return len(self.time)


@numba.njit(cache=True, nogil=True)
def _alias_table(prob):
    """Walker/Vose alias table of a probability vector: (threshold, alias)."""
    K = prob.shape[0]
    scaled = prob * K
    thresh = np.ones(K)
    alias = np.arange(K)
    small = np.empty(K, np.int64)
    large = np.empty(K, np.int64)
    ns = nl = 0
    for k in range(K):
        if scaled[k] < 1.0:
            small[ns] = k
            ns += 1
        else:
            large[nl] = k
            nl += 1
    while ns > 0 and nl > 0:
        ns -= 1
        s = small[ns]
        g = large[nl - 1]
        thresh[s] = scaled[s]
        alias[s] = g
        scaled[g] -= 1.0 - scaled[s]
        if scaled[g] < 1.0:
            nl -= 1
            small[ns] = g
            ns += 1
    return thresh, alias


def _uniform(raw):
    """53-bit uniform on [0, 1) from a raw 64-bit draw."""
    return np.int64(raw >> np.uint64(11)) * (1.0 / 9007199254740992.0)


_uniform_jit = numba.njit(cache=True, inline="always")(_uniform)


def poisson_cdf(mean: float) -> np.ndarray:
    """CDF of Poisson(mean) on 0, 1, ..., up to where it reaches 1 in float64."""
    if mean > 700:  # exp(-mean) underflows; far beyond any city here
        raise ValueError(f"arrivals per second {mean} too large for the inverse-transform sampler")
    pmf, cdf, k = np.exp(-mean), [], 0
    total = 0.0
    while True:
        total += pmf
        cdf.append(total)
        k += 1
        pmf *= mean / k
        if total >= 1.0 or (k > mean and pmf < 1e-17):
            break
    return np.array(cdf)


GUIDE = 1024  # buckets of the guide table that starts the inverse-transform search


def guide_table(cdf: np.ndarray) -> np.ndarray:
    """guide[g] = min{k : cdf[k] > g / GUIDE}: where the search for u in [g/G, (g+1)/G) may start."""
    return np.searchsorted(cdf, np.arange(GUIDE) / GUIDE, side="right").clip(max=len(cdf) - 1)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _counts(raw, cdf, guide):
    """Inverse transform per second: b[t] = min{k : u_t < cdf[k]} (the tail beyond the table is ~1e-17)."""
    T = raw.shape[0]
    K = cdf.shape[0]
    G = guide.shape[0]
    out = np.empty(T, np.int64)
    for t in range(T):
        u = _uniform_jit(raw[t])
        k = guide[np.uintp(np.int64(u * G))]
        while k < K - 1 and u >= cdf[np.uintp(k)]:
            k += 1
        out[t] = k
    return out


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _marks(raw, thresh, alias, n):
    """(origin, destination) of each passenger from one raw draw each (alias method)."""
    N = raw.shape[0]
    K = thresh.shape[0]
    orig_of = np.empty(K, np.int32)
    dest_of = np.empty(K, np.int32)
    for k in range(K):
        orig_of[k] = k // n
        dest_of[k] = k % n
    origin = np.empty(N, np.int32)
    dest = np.empty(N, np.int32)
    for a in range(N):
        x = _uniform_jit(raw[a]) * K
        ki = min(np.int64(x), K - 1)
        k = np.uintp(ki)
        if x - ki >= thresh[k]:
            k = np.uintp(alias[k])
        origin[a] = orig_of[k]
        dest[a] = dest_of[k]
    return origin, dest


def sample_arrivals(lam: np.ndarray, horizon_s: int, rng: np.random.Generator) -> Arrivals:
    """Draw all passengers of one episode of ``horizon_s`` steps (see the module docstring)."""
    n = lam.shape[0]
    flat = np.asarray(lam, dtype=np.float64).ravel()
    total = flat.sum()
    bits = rng.bit_generator
    cdf = poisson_cdf(total)
    counts = _counts(bits.random_raw(int(horizon_s)), cdf, guide_table(cdf))
    time = np.repeat(np.arange(int(horizon_s), dtype=np.int32), counts)
    thresh, alias = _alias_table(flat / total)
    # A zero-rate pair has threshold 0 and is always replaced by its alias: never drawn.
    origin, dest = _marks(bits.random_raw(len(time)), thresh, alias, n)
    return Arrivals(time=time, origin=origin, dest=dest)


def with_patience(arrivals: Arrivals, patience_s: float | None, rng: np.random.Generator) -> Arrivals:
    """``arrivals`` with an exponential patience of mean ``patience_s`` each, in arrival order (None: unchanged)."""
    if patience_s is None:
        return arrivals
    return arrivals._replace(patience=rng.exponential(float(patience_s), arrivals.count))


def piecewise(demand, horizon_s: int) -> tuple[np.ndarray, np.ndarray]:
    """(rates (B, n, n), the step at which each bin starts (B,)) of ``demand`` (see the module docstring).

    Checks that ``horizon_s`` lies within the bins of a multi-bin demand.
    """
    if isinstance(demand, np.ndarray) or not hasattr(demand, "rates"):
        return np.asarray(demand, dtype=np.float64)[None], np.zeros(1, np.int64)
    from sim.scenario import check_horizon

    check_horizon(horizon_s, demand.span_s, demand.bins)
    return np.asarray(demand.rates, dtype=np.float64), np.asarray(demand.bin_offsets_s, dtype=np.int64)


def bin_edges(starts: np.ndarray, horizon_s: int) -> np.ndarray:
    """(B + 1,) steps: bin b covers steps edges[b] .. edges[b + 1] - 1 of a ``horizon_s``-step episode."""
    return np.append(np.minimum(starts, horizon_s), horizon_s).astype(np.int64)


def sample_piecewise(rates: np.ndarray, starts: np.ndarray, horizon_s: int,
                     rng: np.random.Generator) -> Arrivals:
    """Passengers of piecewise-constant rates ``rates[b]`` from step ``starts[b]`` on (the module docstring).

    One bin is :func:`sample_arrivals` itself (the same draws, bit for bit).
    """
    if len(rates) == 1:
        return sample_arrivals(rates[0], horizon_s, rng)
    T, n = int(horizon_s), rates.shape[1]
    edges = bin_edges(starts, T)
    tables = _bin_tables(np.ascontiguousarray(rates, dtype=np.float64).tobytes(), rates.shape)
    bits = rng.bit_generator
    raw = bits.random_raw(T)  # as sample_arrivals: one uniform per second first, then one per passenger
    counts = np.zeros(T, np.int64)
    for b, (cdf, guide, _, _) in enumerate(tables):
        lo, hi = edges[b], edges[b + 1]
        if hi > lo:
            counts[lo:hi] = _counts(raw[lo:hi], cdf, guide)
    time = np.repeat(np.arange(T, dtype=np.int32), counts)
    marks = bits.random_raw(len(time))
    cut = np.searchsorted(time, edges, side="left")  # the first passenger of each bin
    origin, dest = np.empty(len(time), np.int32), np.empty(len(time), np.int32)
    for b, (_, _, thresh, alias) in enumerate(tables):
        a, z = cut[b], cut[b + 1]
        if z > a:  # a bin with passengers has Lambda_b > 0, so it has an alias table
            origin[a:z], dest[a:z] = _marks(marks[a:z], thresh, alias, n)
    return Arrivals(time=time, origin=origin, dest=dest)


@functools.lru_cache(maxsize=8)
def _bin_tables(rates: bytes, shape: tuple[int, int, int]) -> list[tuple]:
    """Per bin: the count CDF and its guide table, and the marks' alias table (None for a bin without
    demand). Cached by the rates' bytes: every episode of a run draws from the same bins."""
    out = []
    for lam in np.frombuffer(rates, dtype=np.float64).reshape(shape):
        cdf = poisson_cdf(float(lam.sum()))
        flat = lam.ravel()
        thresh, alias = _alias_table(flat / flat.sum()) if flat.sum() > 0 else (None, None)
        out.append((cdf, guide_table(cdf), thresh, alias))
    return out


def sample_episode(demand, horizon_s: int, ss: np.random.SeedSequence,
                   patience_s: float | None = None) -> Arrivals:
    """The passengers of the episode whose SeedSequence is ``ss`` (with patience of that mean, if given).

    ``demand``: an (n, n) rate matrix or a binned demand (see the module docstring).
    """
    arrivals = sample_piecewise(*piecewise(demand, horizon_s), horizon_s, episode_streams(ss)["arrivals"])
    if patience_s is None:
        return arrivals
    return with_patience(arrivals, patience_s, patience_rng(ss))


_NONE = np.zeros(0, np.int32)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _deadline_order(time, tau, horizon):
    """Counting sort of the deadlines d_k < T by step (O(N + T), ties in arrival order): (d_k, k)."""
    N = time.shape[0]
    start = np.zeros(horizon + 1, np.int64)  # passengers per deadline step, then where each step begins
    dead = np.empty(N, np.int64)
    for k in range(N):
        d = time[k] + np.floor(tau[k]) + 1.0  # in float64, so that a huge tau cannot overflow
        dead[k] = np.int64(d) if d < horizon else horizon  # T: the deadline never comes
        start[dead[k]] += 1
    M = N - start[horizon]
    pos = 0
    for s in range(horizon):
        c = start[s]
        start[s] = pos
        pos += c
    ab_time = np.empty(M, np.int32)
    ab_who = np.empty(M, np.int32)
    for k in range(N):
        d = dead[k]
        if d < horizon:
            ab_time[start[d]] = d
            ab_who[start[d]] = k
            start[d] += 1
    return ab_time, ab_who


def deadlines(arrivals: Arrivals, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(d_k ascending, k) for the passengers whose deadline d_k = a_k + floor(tau_k) + 1 comes before T.

    d_k is the first step at which passenger k's wait would exceed its patience tau_k, where
    :mod:`sim.core` lets it leave. Empty without patience.
    """
    tau = arrivals.patience
    if tau is None:
        return _NONE, _NONE
    tau = np.ascontiguousarray(tau, dtype=np.float64)
    if tau.shape != arrivals.time.shape or not (tau >= 0).all():  # also rejects NaN
        raise ValueError("patience must be one number >= 0 per passenger")
    return _deadline_order(np.ascontiguousarray(arrivals.time, dtype=np.int64), tau, int(horizon))


#: The seed of the paper's test episode: "the number of total passengers is 46377 within 10 hours
#: when the initial random seed is set to 0" (Section 6.2).
PAPER_EPISODE_SEED = 0


def paper_episode(demand, horizon_s: int, seed: int = PAPER_EPISODE_SEED,
                  patience_s: float | None = None) -> Arrivals:
    """The paper's own test episode, drawn as the authors' simulator draws it.

    Every second t and ordered pair (i, j), one passenger with probability
    p_ij = 1 - exp(-lambda_ij) (a Bernoulli, not Poisson, count per second),
    from numpy's legacy generator seeded ``seed``: origin by origin in matrix
    order (ascending LocationID), each origin draws a (T, n) block of uniforms
    and a passenger arrives at t for j when p_ij > u[t, j]. On the published
    8-9 AM matrix of the paper's 20 zones this gives exactly 46,377 arrivals
    in 36,000 s, the paper's figure (``paper/README.md``). Passengers of one
    second queue by origin, then destination. The authors drew no patience: with
    ``patience_s`` it comes from ``patience_rng(SeedSequence(seed))``, apart from
    the legacy stream, so the passengers stay exactly the authors'.

    With time bins (``demand`` binned, see the module docstring) second t of bin b uses
    p_ij(b) = 1 - exp(-lambda_ij(b)) against the same uniforms; one bin is the authors' draw.
    """
    rates, starts = piecewise(demand, horizon_s)
    n = rates.shape[1]
    p = 1.0 - np.exp(-rates)  # as the authors compute it (not expm1): the same floats, the same draws
    # p of each second's bin: one row per second with bins, one row for every second without
    step_bin = np.repeat(np.arange(len(p)), np.diff(bin_edges(starts, int(horizon_s)))) if len(p) > 1 else [0]
    rs = np.random.RandomState(seed)  # the legacy generator: its stream is what the authors drew
    times, origins, dests = [], [], []
    for i in range(n):
        t, j = np.nonzero(p[step_bin, i] > rs.uniform(0.0, 1.0, size=(int(horizon_s), n)))
        times.append(t)
        origins.append(np.full(len(t), i))
        dests.append(j)
    time, origin, dest = (np.concatenate(x) for x in (times, origins, dests))
    order = np.lexsort((dest, origin, time))
    arrivals = Arrivals(time=time[order].astype(np.int32), origin=origin[order].astype(np.int32),
                        dest=dest[order].astype(np.int32))
    if patience_s is None:
        return arrivals
    return with_patience(arrivals, patience_s, patience_rng(np.random.SeedSequence(seed)))
