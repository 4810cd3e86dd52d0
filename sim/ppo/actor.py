"""The PPO policy acting in compiled code: the agent's policy network as numba, for rollouts and greedy play.

Acting costs one small forward pass per decision for B episodes at once; in torch that pass is mostly
framework overhead per call, so the rollouts run it here instead, inside the compiled loop of
:mod:`sim.ppo.rollout`, and torch only learns. :func:`pack` copies the policy network's weights from
the torch agent (:mod:`sim.ppo.agent`) into one float32 vector and a layout of int64 (what each part
is and where), the same for both architectures, so that one compiled function serves both. The
forward pass is the torch network's function in float32 (its rounding may differ from torch's in the
last bits: acting and learning never need the same bits, and acting is always done here).

Layout: ``[arch, D, n, C, L, H, E, F, X, S, A, offset_0, offset_1, ...]``: the architecture (0 mlp,
1 shared), the observation size D, zones n, choices C = k + 1, hidden layers L (mlp), hidden units H,
embedding E (shared), per-zone blocks F and extra values X (shared), fixed zone features S (shared),
the activation A (0 tanh, 1 relu), then each weight's offset in the vector (the mlp's weights as torch keeps them, (out, in), for products
W x^T with the batch as columns, the faster form for a few episodes; the shared network's as (in, out),
for its rows of zones; each weight's bias after it). The
shared network's value (its readout of the same embeddings) comes with its logits; the mlp's value
is a network of its own, which only the learner runs.
"""

from __future__ import annotations

import numpy as np
import torch

from sim.jit import numba

MLP, SHARED = 0, 1
TANH, RELU = 0, 1
_HEADER = 11  # layout entries before the offsets


def pack(agent) -> tuple[np.ndarray, np.ndarray]:
    """The policy network of ``agent`` (:class:`sim.ppo.agent.Agent` or ``SharedAgent``) as (params, layout)."""
    from sim.ppo.agent import Agent, SharedAgent

    with torch.no_grad():
        if isinstance(agent, Agent):
            linears = [m for m in agent.actor if isinstance(m, torch.nn.Linear)]
            parts = [t for lin in linears for t in (lin.weight, lin.bias)]  # (out, in): y^T = W x^T
            D, H = linears[0].in_features, linears[0].out_features
            header = [MLP, D, agent.n_nodes, agent.n_choices, len(linears) - 1, H, 0, 0, 0, 0, TANH]
        elif isinstance(agent, SharedAgent):
            E = agent.embed
            parts = [agent.enc1.weight.T, agent.enc1.bias, agent.enc2.weight.T, agent.enc2.bias,
                     agent.head.weight.T, agent.head.bias]
            H = agent.enc2.out_features
            D = agent.n_nodes * agent.blocks + agent.extra
            header = [SHARED, D, agent.n_nodes, agent.n_choices, 2, H, E, agent.blocks, agent.extra,
                      agent.static.shape[1], {"tanh": TANH, "relu": RELU}[agent.activation]]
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


@numba.njit(cache=True, nogil=True, inline="always")
def _tanh(v):
    """tanh as 1 - 2 / (exp(2 v) + 1), one exp; |v| capped at 9, where tanh is 1 to float32 precision, so that
    the exp never underflows into denormal numbers (slow on x86)."""
    v = min(max(v, np.float32(-9.0)), np.float32(9.0))
    return np.float32(1.0) - np.float32(2.0) / (np.exp(np.float32(2.0) * v) + np.float32(1.0))


@numba.njit(cache=True, nogil=True)
def _tanh_rows(y, b):
    """tanh(y + b), row by row."""
    for r in range(y.shape[0]):
        for c in range(y.shape[1]):
            y[r, c] = _tanh(y[r, c] + b[c])


@numba.njit(cache=True, nogil=True)
def _activate(y, b, relu):
    if relu:
        for r in range(y.shape[0]):
            for c in range(y.shape[1]):
                y[r, c] = max(y[r, c] + b[c], np.float32(0.0))
    else:
        _tanh_rows(y, b)


@numba.njit(cache=True, nogil=True)
def _dense(x, params, w_off, b_off, out_dim, act):
    """x @ W + b (W (in, out) at ``w_off``, b at ``b_off``), through tanh when ``act``."""
    y = np.dot(x, _matrix(params, w_off, x.shape[1], out_dim))
    b = params[b_off : b_off + out_dim]
    if act:
        _tanh_rows(y, b)
    else:
        for r in range(y.shape[0]):
            for c in range(out_dim):
                y[r, c] += b[c]
    return y


@numba.njit(cache=True, nogil=True)
def _dense_t(xt, params, w_off, b_off, out_dim, act):
    """W x^T + b for activations held as columns (``xt`` (in, B)), through tanh when ``act``: (out, B)."""
    y = np.dot(_matrix(params, w_off, out_dim, xt.shape[0]), xt)
    for r in range(out_dim):
        b = params[b_off + r]
        for c in range(y.shape[1]):
            v = y[r, c] + b
            y[r, c] = _tanh(v) if act else v
    return y


@numba.njit(cache=True, nogil=True)
def _mlp_logits(o, params, layout, out):
    B = o.shape[0]
    n, C, L, H = layout[2], layout[3], layout[4], layout[5]
    x = np.ascontiguousarray(o.T)
    for layer in range(L):
        x = _dense_t(x, params, layout[_HEADER + 2 * layer], layout[_HEADER + 2 * layer + 1], H, True)
    y = _dense_t(x, params, layout[_HEADER + 2 * L], layout[_HEADER + 2 * L + 1], n * C, False)
    for b in range(B):
        for i in range(n):
            for c in range(C):
                out[b, i, c] = y[i * C + c, b]


# No fastmath here (nor anywhere in the actor): with reassociation or contraction, LLVM may order the sums
# differently in a fresh compile and in the code numba loads from its cache, and the same policy would then
# act differently in a stage that compiled it and in one that loaded it.
@numba.njit(cache=True, nogil=True)
def _shared_logits(o, params, layout, nbr, dnorm, static, out, value):
    B = o.shape[0]
    n, C, H, E, F, X, S = layout[2], layout[3], layout[5], layout[6], layout[7], layout[8], layout[9]
    k = C - 1
    off = layout[_HEADER:]
    inputs = 3 * F + S + X
    z = np.zeros((B * n, inputs), np.float32)
    own = np.empty((n, F), np.float32)
    for b in range(B):
        for f in range(F):  # zone i's features as row i, and the mean of all zones' feature f
            s = np.float32(0.0)
            for i in range(n):
                x = o[b, f * n + i]
                own[i, f] = x
                s += x
            mean_all = s / np.float32(n)
            for i in range(n):
                z[b * n + i, 2 * F + f] = mean_all
        for i in range(n):
            r = b * n + i
            for f in range(F):
                z[r, f] = own[i, f]
            for c in range(k):  # the neighbours' sum, neighbour by neighbour: one sum per feature, side by side
                j = nbr[i, c]
                for f in range(F):
                    z[r, F + f] += own[j, f]
            for f in range(F):
                z[r, F + f] /= np.float32(k)
            for q in range(S):
                z[r, 3 * F + q] = static[i, q]
            for q in range(X):
                z[r, 3 * F + S + q] = o[b, F * n + q]
    relu = layout[10] == RELU
    h = np.dot(z, _matrix(params, off[0], inputs, H))
    _activate(h, params[off[1] : off[1] + H], relu)
    h = np.dot(h, _matrix(params, off[2], H, H))
    _activate(h, params[off[3] : off[3] + H], relu)
    y = np.dot(h, _matrix(params, off[4], H, 2 * E + 3))  # [query | key | keep | reach | value] per zone
    bias = params[off[5] : off[5] + 2 * E + 3]
    for r in range(B * n):
        for c in range(2 * E + 3):
            y[r, c] += bias[c]
    q_ = np.ascontiguousarray(y[:, :E])
    k_ = np.ascontiguousarray(y[:, E : 2 * E])
    for b in range(B):
        scores = np.dot(q_[b * n : (b + 1) * n], k_[b * n : (b + 1) * n].T)  # (n, n): q_i . k_j
        v = np.float32(0.0)
        for i in range(n):
            r = b * n + i
            reach = y[r, 2 * E + 1]
            v += y[r, 2 * E + 2]
            out[b, i, 0] = y[r, 2 * E]
            for c in range(k):
                out[b, i, c + 1] = scores[i, nbr[i, c]] + reach * dnorm[i, c]
        value[b] = v


@numba.njit(cache=True, nogil=True)
def forward(o, params, layout, nbr, dnorm, static, out, value):
    """The policy's logits (B, n, C) of normalised observations ``o`` (B, D) float32, into ``out``; and, for
    the shared network, its value (B,) into ``value`` (the mlp leaves it as it is)."""
    if layout[0] == MLP:
        _mlp_logits(o, params, layout, out)
    else:
        _shared_logits(o, params, layout, nbr, dnorm, static, out, value)


def has_value(layout: np.ndarray) -> bool:
    """Whether :func:`forward` gives the value too (the shared network)."""
    return int(layout[0]) == SHARED


@numba.njit(cache=True, nogil=True)
def choose(lg, u, greedy, act, logp):
    """Each head's action: its most likely choice (``greedy``, the first on ties), else the inverse-CDF draw
    of uniform ``u[b, i]`` from its softmax; ``logp[b]`` the log-probability of episode b's joint action
    (the sum over its heads)."""
    B, n, C = lg.shape
    w = np.empty(C, np.float32)
    for b in range(B):
        lp = 0.0
        for i in range(n):
            best = 0
            top = lg[b, i, 0]
            for c in range(1, C):
                if lg[b, i, c] > top:
                    top = lg[b, i, c]
                    best = c
            total = np.float32(0.0)
            for c in range(C):
                w[c] = np.exp(lg[b, i, c] - top)
                total += w[c]
            pick = best
            if not greedy:
                target = np.float32(u[b, i]) * total
                acc = np.float32(0.0)
                pick = C - 1
                for c in range(C):
                    acc += w[c]
                    if acc > target:
                        pick = c
                        break
            act[b, i] = pick
            lp += np.float64(lg[b, i, pick] - top) - np.log(np.float64(total))
        logp[b] = lp
