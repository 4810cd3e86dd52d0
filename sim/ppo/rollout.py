"""A batch of whole episodes played by the PPO policy in one compiled call (:func:`play`).

All B episodes of a rollout start at step 0 and decide at the same steps, so they are stepped together:
at each decision the compiled loop observes them (the observation of :class:`sim.env.Encoding`),
updates the running normaliser of the observations, runs the policy network (:mod:`sim.ppo.actor`),
chooses each zone's action (a draw, or the most likely in greedy play), turns the actions into moves
(floor(dpr * idle) vehicles to the chosen neighbour) and advances each episode to its next decision
with the core's kernel (:mod:`sim.core`). Nothing returns to Python until the horizon. It records what
the learner needs: the normalised observations, the actions, and each decision's reward parts (the
mean queue of the interval, weighted as the objective says, the EVMT dispatched, the riders who left).

The rewards, their scaling and the values are the learner's (:mod:`sim.ppo.algorithm`): none of them
changes what the policy does during the rollout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.contracts.demand_model import DAY_S
from sim.core import BatchSim, due_buckets, moves_and_advance
from sim.jit import borrow, numba
from sim.ppo import actor
from sim.state import AB_LAST

_EPS = 1e-9  # the floor of dpr * v against binary rounding, as sim.env.Encoding.actions_to_y


@numba.njit(cache=True, nogil=True)
def _observe(st, net, K, scale, time_on, day_start, horizon, due, raw):
    """The raw observation (B, D) float64 of the current decision state (sim.env.Encoding.observe_arrays)."""
    B, n = st.v.shape
    due_buckets(st, net, K, due)
    for b in range(B):
        for i in range(n):
            raw[b, i] = st.qlen[b, i] / scale
            raw[b, n + i] = st.v[b, i] / scale
            later = st.in_transit[b, i]
            for k in range(K):
                raw[b, (2 + k) * n + i] = due[b, k, i] / scale
                later -= due[b, k, i]
            raw[b, (2 + K) * n + i] = later / scale
        if time_on:
            t = st.t[b]
            angle = 2.0 * math.pi * (day_start + t) / DAY_S
            base = (3 + K) * n
            raw[b, base] = np.float32(math.sin(angle))
            raw[b, base + 1] = np.float32(math.cos(angle))
            raw[b, base + 2] = np.float32(t / horizon)


@numba.njit(cache=True, nogil=True)
def _update_rms(raw, mean, var, count, groups, n_groups):
    """Chan et al.'s parallel update of the running mean and variance by the B rows of ``raw``, pooled
    over the positions of each group (``groups[d]``: position d's, 0 .. n_groups - 1)."""
    B, D = raw.shape
    s = np.zeros(n_groups)
    size = np.zeros(n_groups)
    for d in range(D):
        g = groups[d]
        for b in range(B):
            s[g] += raw[b, d]
        size[g] += B
    m = s / np.maximum(size, 1.0)
    sq = np.zeros(n_groups)
    for d in range(D):
        g = groups[d]
        for b in range(B):
            sq[g] += (raw[b, d] - m[g]) ** 2
    for d in range(D):
        g = groups[d]
        c, nb = count[d], size[g]
        total = c + nb
        delta = m[g] - mean[d]
        m2 = var[d] * c + sq[g] + delta * delta * c * nb / total
        mean[d] = mean[d] + delta * nb / total
        var[d] = m2 / total
        count[d] = total


@numba.njit(cache=True, nogil=True)
def _normalise(raw, mean, var, on, out):
    B, D = raw.shape
    for b in range(B):
        for d in range(D):
            if on:
                x = (raw[b, d] - mean[d]) / math.sqrt(var[d] + 1e-8)
                out[b, d] = min(max(x, -10.0), 10.0)
            else:
                out[b, d] = raw[b, d]


@numba.njit(cache=True, nogil=True)
def play(st, net, K, scale, time_on, day_start, horizon, dest, dpr, params, layout, nbr, dnorm, static,
         norm, mean, var, count, groups, n_groups, learn, u, greedy, obs_out, act_out, logp_out, value_out,
         queue_out, evmt_out, left_out, final_out, final_value, weighted):
    """Play every episode of the batch to its horizon (module docstring); returns the decisions made.

    ``norm``: observations are normalised by (mean, var); ``learn``: the normaliser is updated by every
    decision's observations first (training), else left as it is. ``u`` (T, B, n): the uniforms of the
    draws (unused when ``greedy``). Outputs: ``obs_out`` (T, B, D) float32 (as the policy saw them),
    ``act_out`` (T, B, n), ``logp_out`` (T, B) the log-probability of each joint action, ``value_out``
    (T, B) the shared network's value of each state (the mlp's is left as it is), ``queue_out``/
    ``evmt_out``/``left_out`` (T, B), ``final_out`` (B, D) the normalised observation at the horizon
    and ``final_value`` (B,) its value (the bootstrap).
    """
    st, net = borrow(st), borrow(net)
    B, n = st.v.shape
    D = obs_out.shape[2]
    C = dest.shape[1]
    raw = np.zeros((B, D))
    o = np.zeros((B, D), np.float32)
    lg = np.zeros((B, n, C), np.float32)
    act = np.zeros((B, n), np.int64)
    due = np.zeros((B, K, n), np.int64)
    moves = np.zeros((n + 1, 3), np.int64)
    asked = np.zeros(n, np.int64)
    T = obs_out.shape[0]
    t = 0
    while t < T:
        alive = False
        for b in range(B):
            alive |= not st.done[b]
        if not alive:
            break
        _observe(st, net, K, scale, time_on, day_start, horizon, due, raw)
        if norm and learn:
            _update_rms(raw, mean, var, count, groups, n_groups)
        _normalise(raw, mean, var, norm, o)
        obs_out[t] = o
        actor.forward(o, params, layout, nbr, dnorm, static, lg, value_out[t])
        actor.choose(lg, u[t], greedy, act, logp_out[t])
        act_out[t] = act
        for b in range(B):
            if st.done[b]:
                continue
            m = 0
            for i in range(n):
                a = act[b, i]
                if a > 0:
                    amount = int(math.floor(dpr * st.v[b, i] + _EPS))
                    if amount > 0:
                        moves[m, 0], moves[m, 1], moves[m, 2] = i, dest[i, a], amount
                        m += 1
            moves_and_advance(st, net, b, moves, m, False, asked)
            steps = max(st.last_steps[b], 1)
            queue_out[t, b] = (st.last_warea[b] if weighted else st.last_area[b]) / steps
            evmt_out[t, b] = st.last_evmt[b]
            left_out[t, b] = st.ab_count[b, AB_LAST]
        t += 1
    _observe(st, net, K, scale, time_on, day_start, horizon, due, raw)
    _normalise(raw, mean, var, norm, final_out)
    actor.forward(final_out, params, layout, nbr, dnorm, static, lg, final_value)
    return t


@dataclass
class Played:
    """What one call of :func:`play_loaded` recorded (T decisions of B episodes)."""

    obs: np.ndarray  # (T, B, D) float32, normalised
    actions: np.ndarray  # (T, B, n)
    logp: np.ndarray  # (T, B) log-probability of each joint action
    value: np.ndarray | None  # (T, B) the value of each state, where the compiled actor gives it (shared)
    queue: np.ndarray  # (T, B) the reward's queue term of each decision
    evmt: np.ndarray  # (T, B) its EVMT
    left: np.ndarray  # (T, B) riders who left unserved in its interval
    final_obs: np.ndarray  # (B, D) float32, normalised
    final_value: np.ndarray | None  # (B,) its value, as ``value``


def play_loaded(sim: BatchSim, enc, agent, rms, u: np.ndarray | None, learn: bool, greedy: bool) -> Played:
    """Play the episodes loaded into ``sim`` (all at step 0) to their horizon with ``agent``'s policy through
    ``enc`` (normaliser ``rms``, updated when ``learn``; ``u`` the draws' uniforms, None when ``greedy``)."""
    B, T, D = sim.batch_size, sim.decisions, enc.obs_dim
    if (sim.t != 0).any():
        raise ValueError("every episode of the batch must be at its first decision")
    params, layout = actor.pack(agent)
    dest = np.ascontiguousarray(enc.dest, np.int64)
    nbr, dnorm, static = actor.context(agent, enc.n, dest.shape[1] - 1)
    norm = rms is not None
    mean = rms.mean if norm else np.zeros(D)
    var = rms.var if norm else np.ones(D)
    count = np.array(np.broadcast_to(rms.count, (D,)), np.float64) if norm else np.zeros(D)
    groups = np.arange(D) if not norm or rms.groups is None else rms.groups
    value, final_value = np.zeros((T, B), np.float32), np.zeros(B, np.float32)
    out = Played(np.zeros((T, B, D), np.float32), np.zeros((T, B, enc.n), np.int64), np.zeros((T, B)), value,
                 np.zeros((T, B)), np.zeros((T, B)), np.zeros((T, B)), np.zeros((B, D), np.float32), final_value)
    u = np.zeros((T, B, enc.n)) if u is None else np.ascontiguousarray(u, np.float64)
    play(sim.st, sim.net, enc.k_intervals, float(enc.scale), bool(enc.time_features),
         float(enc.scenario.day_start_s or 0), float(enc.horizon_s), dest, float(enc.dpr), params, layout, nbr, dnorm,
         static, norm, mean, var, count, groups, int(groups.max()) + 1, learn, u, greedy, out.obs, out.actions,
         out.logp, value, out.queue, out.evmt, out.left, out.final_obs, final_value, bool(enc.objective.weighted))
    if not actor.has_value(layout):
        out.value = out.final_value = None
    if norm:
        rms.mean, rms.var, rms.count = mean, var, count
    return out


class Player:
    """A batch of B episodes of an encoding's SMDP (a :class:`sim.core.BatchSim`), played by a policy."""

    def __init__(self, enc, batch: int):
        self.enc = enc
        self.sim = BatchSim(enc.scenario, int(batch), enc.horizon_s, enc.objective.interval_s,
                            queue_weights=enc.objective.queue_weights)

    def play(self, arrivals: list, agent, rms, u: np.ndarray | None, learn: bool, greedy: bool = False) -> Played:
        """Play the episodes ``arrivals`` with ``agent``'s policy (:func:`play_loaded`)."""
        self.sim.reset(arrivals)
        return play_loaded(self.sim, self.enc, agent, rms, u, learn, greedy)
