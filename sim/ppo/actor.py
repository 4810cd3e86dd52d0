"""The PPO policy acting in compiled code: the agent's policy network as numba, for rollouts and greedy play.

Acting costs one small forward pass per decision for B episodes at once; in torch that pass is mostly
framework overhead per call, so the rollouts run it here instead, inside the compiled loop of
:mod:`sim.ppo.rollout`, and torch only learns. :func:`pack` copies the policy network's weights from
the torch agent (:mod:`sim.ppo.agent`) into one float32 vector and a layout of int64 (what each part
is and where), the same for both architectures, so that one compiled function serves both. The
forward pass is the torch network's function in float32 (its rounding may differ from torch's in the
last bits: acting and learning never need the same bits, and acting is always done here).

Layout: ``[arch, D, n, C, L, H, E, F, X, S, offset_0, offset_1, ...]``: the architecture (0 mlp,
1 shared), the observation size D, zones n, choices C = k + 1, hidden layers L (mlp), hidden units H,
embedding E (shared), per-zone blocks F and extra values X (shared), fixed zone features S (shared),
then each weight's offset in the vector (weights as (in, out) matrices, biases after them).
"""

from __future__ import annotations

import numpy as np
import torch

from sim.jit import numba

MLP, SHARED = 0, 1
_HEADER = 10  # layout entries before the offsets


def pack(agent) -> tuple[np.ndarray, np.ndarray]:
    """The policy network of ``agent`` (:class:`sim.ppo.agent.Agent` or ``SharedAgent``) as (params, layout)."""
    from sim.ppo.agent import Agent, SharedAgent

    with torch.no_grad():
        if isinstance(agent, Agent):
            linears = [m for m in agent.actor if isinstance(m, torch.nn.Linear)]
            parts = [t for lin in linears for t in (lin.weight.T, lin.bias)]
            D, H = linears[0].in_features, linears[0].out_features
            header = [MLP, D, agent.n_nodes, agent.n_choices, len(linears) - 1, H, 0, 0, 0, 0]
        elif isinstance(agent, SharedAgent):
            parts = [agent.enc1.weight.T, agent.enc1.bias, agent.enc2.weight.T, agent.enc2.bias,
                     agent.query.weight.T, agent.key.weight.T, agent.keep.weight[0], agent.keep.bias,
                     agent.reach.weight[0], agent.reach.bias]
            H, E = agent.enc2.out_features, agent.query.out_features
            D = agent.n_nodes * agent.blocks + agent.extra
            header = [SHARED, D, agent.n_nodes, agent.n_choices, 2, H, E, agent.blocks, agent.extra,
                      agent.static.shape[1]]
        else:
            raise TypeError(f"no compiled actor for {type(agent).__name__}")
        flat = [np.ascontiguousarray(p.detach().cpu().numpy(), dtype=np.float32).ravel() for p in parts]
    offsets = np.cumsum([0] + [len(f) for f in flat[:-1]])
    return np.concatenate(flat), np.array(header + offsets.tolist(), np.int64)


def context(agent, n: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shared architecture's fixed inputs (Neighbor(i), scaled distances, zone features); placeholders
    of the right types for the mlp."""
    if hasattr(agent, "nbr"):
        return (np.ascontiguousarray(agent.nbr.cpu().numpy(), np.int64),
                np.ascontiguousarray(agent.dnorm.cpu().numpy(), np.float32),
                np.ascontiguousarray(agent.static.cpu().numpy(), np.float32))
    return np.zeros((n, k), np.int64), np.zeros((n, k), np.float32), np.zeros((n, 0), np.float32)


@numba.njit(cache=True, nogil=True)
def _matrix(params, offset, rows, cols):
    return params[offset : offset + rows * cols].reshape(rows, cols)


@numba.njit(cache=True, nogil=True)
def _dense(x, params, w_off, b_off, out_dim, act):
    """x @ W + b (W (in, out) at ``w_off``, b at ``b_off``), through tanh when ``act``."""
    y = np.dot(x, _matrix(params, w_off, x.shape[1], out_dim))
    b = params[b_off : b_off + out_dim]
    for r in range(y.shape[0]):
        for c in range(out_dim):
            v = y[r, c] + b[c]
            y[r, c] = np.tanh(v) if act else v
    return y


@numba.njit(cache=True, nogil=True)
def _mlp_logits(o, params, layout, out):
    B = o.shape[0]
    n, C, L, H = layout[2], layout[3], layout[4], layout[5]
    x = o
    for layer in range(L):
        x = _dense(x, params, layout[_HEADER + 2 * layer], layout[_HEADER + 2 * layer + 1], H, True)
    y = _dense(x, params, layout[_HEADER + 2 * L], layout[_HEADER + 2 * L + 1], n * C, False)
    for b in range(B):
        for i in range(n):
            for c in range(C):
                out[b, i, c] = y[b, i * C + c]


@numba.njit(cache=True, nogil=True)
def _shared_logits(o, params, layout, nbr, dnorm, static, out):
    B = o.shape[0]
    n, C, H, E, F, X, S = layout[2], layout[3], layout[5], layout[6], layout[7], layout[8], layout[9]
    k = C - 1
    off = layout[_HEADER:]
    inputs = 3 * F + S + X
    z = np.zeros((B * n, inputs), np.float32)
    for b in range(B):
        for f in range(F):  # the mean of all zones' feature f
            s = np.float32(0.0)
            for i in range(n):
                s += o[b, f * n + i]
            mean_all = s / np.float32(n)
            for i in range(n):
                r = b * n + i
                z[r, f] = o[b, f * n + i]
                s = np.float32(0.0)
                for c in range(k):
                    s += o[b, f * n + nbr[i, c]]
                z[r, F + f] = s / np.float32(k)
                z[r, 2 * F + f] = mean_all
        for i in range(n):
            r = b * n + i
            for q in range(S):
                z[r, 3 * F + q] = static[i, q]
            for q in range(X):
                z[r, 3 * F + S + q] = o[b, F * n + q]
    h = _dense(_dense(z, params, off[0], off[1], H, True), params, off[2], off[3], H, True)
    query = np.dot(h, _matrix(params, off[4], H, E))
    key = np.dot(h, _matrix(params, off[5], H, E))
    w_keep, b_keep = params[off[6] : off[6] + H], params[off[7]]
    w_reach, b_reach = params[off[8] : off[8] + H], params[off[9]]
    for b in range(B):
        for i in range(n):
            r = b * n + i
            keep = b_keep
            reach = b_reach
            for u in range(H):
                keep += h[r, u] * w_keep[u]
                reach += h[r, u] * w_reach[u]
            out[b, i, 0] = keep
            for c in range(k):
                rj = b * n + nbr[i, c]
                s = np.float32(0.0)
                for e in range(E):
                    s += query[r, e] * key[rj, e]
                out[b, i, c + 1] = s + reach * dnorm[i, c]


@numba.njit(cache=True, nogil=True)
def logits(o, params, layout, nbr, dnorm, static, out):
    """The policy's logits (B, n, C) of normalised observations ``o`` (B, D) float32, into ``out``."""
    if layout[0] == MLP:
        _mlp_logits(o, params, layout, out)
    else:
        _shared_logits(o, params, layout, nbr, dnorm, static, out)


@numba.njit(cache=True, nogil=True)
def choose(lg, u, greedy, act):
    """Each head's action: its most likely choice (``greedy``, the first on ties), else the inverse-CDF draw
    of uniform ``u[b, i]`` from its softmax."""
    B, n, C = lg.shape
    for b in range(B):
        for i in range(n):
            best = 0
            top = lg[b, i, 0]
            for c in range(1, C):
                if lg[b, i, c] > top:
                    top = lg[b, i, c]
                    best = c
            if greedy:
                act[b, i] = best
                continue
            total = 0.0
            for c in range(C):
                total += np.exp(np.float64(lg[b, i, c]) - top)
            target = u[b, i] * total
            acc = 0.0
            pick = C - 1
            for c in range(C):
                acc += np.exp(np.float64(lg[b, i, c]) - top)
                if acc > target:
                    pick = c
                    break
            act[b, i] = pick
