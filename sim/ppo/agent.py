"""The PPO agent: its policy and value networks, and the running normaliser of its observations.

Two architectures (``ppo.architecture``), both with one categorical head of k + 1 choices per zone
(keep, or send to one of the k nearest neighbours; see :class:`sim.env.Encoding`) and a separate value
network:

* ``mlp`` (:class:`Agent`), the paper's: policy and value are each a multilayer perceptron of the
  whole observation (two tanh layers of 256 units, Section 5.3), initialised by PyTorch's default
  uniform, the policy's output layer scaled down so that the first policy is near uniform. It emits
  n (k + 1) logits from one vector, so it shares nothing between zones and its size grows with n^2.
* ``shared`` (:class:`SharedAgent`): one small network applied to every zone, its parameters shared
  across zones (a graph network in plain torch). Zone i's input is its own features (waiting, idle,
  due, later), the mean of its neighbours' and of all zones', and two fixed features of its demand
  (the arrival rates out of and into it, relative to the mean zone); an encoder of two tanh layers
  gives its embedding h_i. The score of sending to neighbour j is q_i . k_j + (w . h_i) d_ij / d_mean
  (q, k linear in h: who needs, who has, and how far), of keeping a . h_i + c. The value is the sum
  over zones of a linear readout of the same embeddings (the reward is a sum over zones too): one
  trunk for policy and value, as CleanRL's PPO for Atari. Its size does not depend on n, and its cost
  per decision grows with n k, not with n^2 x hidden. Each block of its observation is normalised
  over all zones together (:func:`obs_groups`), so that one zone's count means what another's does.

Observations are normalised by a running mean and variance whose state is saved with the weights
(:mod:`sim.ppo.checkpoint`).

Used by training (:mod:`sim.ppo.algorithm`) and by the trained policy
(:mod:`sim.policies.ppo`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


# ------------------------------------------------------------------ normalisers
class RunningMeanStd:
    """Running mean and variance (Chan et al. parallel update), as tensors for checkpoints.

    ``groups`` (one per position of ``shape``, 1-d only): positions of a group share their statistics,
    pooled over all of them, e.g. every zone's waiting passengers, so that a network shared across zones
    sees every zone's count on one scale. Without it each position has its own."""

    def __init__(self, shape: tuple[int, ...] = (), groups: np.ndarray | None = None):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = np.full(shape, 1e-4)
        self.groups = None if groups is None else np.ascontiguousarray(groups, np.int64)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        if self.groups is None:
            b_mean, b_var, b_count = x.mean(axis=0), x.var(axis=0), np.full(self.mean.shape, x.shape[0])
        else:
            flat = x.reshape(x.shape[0], -1)
            b_mean, b_var, b_count = (np.empty(self.mean.shape) for _ in range(3))
            for g in np.unique(self.groups):
                cols = self.groups == g
                vals = flat[:, cols]
                b_mean[cols], b_var[cols], b_count[cols] = vals.mean(), vals.var(), vals.size
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean = np.asarray(self.mean + delta * b_count / total)
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.var = np.asarray(m2 / total)
        self.count = np.asarray(total)

    def state(self) -> dict:
        return {"mean": torch.from_numpy(self.mean.copy()), "var": torch.from_numpy(self.var.copy()),
                "count": torch.from_numpy(np.asarray(self.count, np.float64).copy())}

    def load(self, state: dict) -> None:
        self.mean = state["mean"].numpy().astype(np.float64)
        self.var = state["var"].numpy().astype(np.float64)
        self.count = state["count"].numpy().astype(np.float64)


def normalize_obs(obs: np.ndarray, rms: RunningMeanStd | None) -> np.ndarray:
    if rms is None:
        return obs.astype(np.float32)
    return np.clip((obs - rms.mean) / np.sqrt(rms.var + 1e-8), -10.0, 10.0).astype(np.float32)


# ------------------------------------------------------------------------ agent
class _Tanh(torch.autograd.Function):
    """tanh computed as 2 sigmoid(2x) - 1, the same function, in less than half of torch's tanh time on the
    CPU; its gradient (1 - tanh^2) by torch's own fused kernel, from the saved output."""

    @staticmethod
    def forward(ctx, x):
        y = torch.sigmoid(2.0 * x).mul_(2.0).sub_(1.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad):
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


def tanh(x: torch.Tensor) -> torch.Tensor:
    return _Tanh.apply(x)


class Tanh(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return tanh(x)


def _mlp(sizes: list[int], out_scale: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1]):
        layers += [nn.Linear(a, b), Tanh()]
    last = nn.Linear(sizes[-2], sizes[-1])
    with torch.no_grad():
        last.weight.mul_(out_scale)
        last.bias.zero_()
    return nn.Sequential(*layers, last)


class _Heads(nn.Module):
    """What both architectures share: sampling, log-probabilities and entropy of n categorical heads."""

    n_nodes: int
    n_choices: int

    def prepare(self, obs: torch.Tensor) -> torch.Tensor:
        """What :meth:`heads` takes: the observations themselves, or inputs computed from them once."""
        return obs

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(logits (B, n, C), value (B,)) of prepared inputs ``x``."""
        raise NotImplementedError

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.heads(self.prepare(obs))[0]

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.heads(self.prepare(obs))[1]

    def evaluate(self, x: torch.Tensor, action: torch.Tensor, entropy_grad: bool = True):
        """(log-prob of ``action``, entropy, value) at prepared inputs ``x`` (the update's minibatch).

        ``entropy_grad=False`` detaches the entropy: it is still reported, but the backward pass
        skips it (the update's loss weighs it by ``ent_coef``, 0 by default, so the gradient is the same).
        Actions are drawn by the compiled actor (:mod:`sim.ppo.actor`), not here.
        """
        lg, value = self.heads(x)
        logp_all = torch.log_softmax(lg, dim=-1)
        logp = logp_all.gather(-1, action.unsqueeze(-1)).squeeze(-1).sum(-1)
        p = logp_all if entropy_grad else logp_all.detach()
        entropy = -(p.exp() * p).sum(-1).sum(-1)
        return logp, entropy, value

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        return self.logits(obs).argmax(-1)


class Agent(_Heads):
    """``mlp``: separate policy and value perceptrons of the whole observation (the paper's)."""

    def __init__(self, obs_dim: int, n_nodes: int, n_choices: int, hidden: int = 256, layers: int = 2):
        super().__init__()
        self.n_nodes, self.n_choices = n_nodes, n_choices
        self.actor = _mlp([obs_dim] + [hidden] * layers + [n_nodes * n_choices], out_scale=0.01)
        self.critic = _mlp([obs_dim] + [hidden] * layers + [1], out_scale=1.0)
        self.obs_dim = obs_dim

    def heads(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.logits(obs), self.value(obs)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs).view(-1, self.n_nodes, self.n_choices)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)


def zone_context(enc) -> dict[str, np.ndarray]:
    """The fixed inputs of the shared architecture for an encoding: Neighbor(i) (n, k), d_ij / mean d over
    those pairs (n, k), and per zone the arrival rates out of and into it over the mean zone's (n, 2)."""
    sc = enc.scenario
    nbr = np.ascontiguousarray(enc.nbr, dtype=np.int64)
    d = np.take_along_axis(np.asarray(sc.dist, np.float64), nbr, axis=1)
    lam = np.asarray(sc.lam, np.float64)
    rates = np.stack([lam.sum(axis=1), lam.sum(axis=0)], axis=1)
    rates = rates / np.maximum(rates.mean(axis=0, keepdims=True), 1e-12)
    return {"nbr": nbr, "dnorm": (d / max(float(d.mean()), 1e-12)).astype(np.float32),
            "static": rates.astype(np.float32)}


class SharedAgent(_Heads):
    """``shared``: one network for every zone, its parameters shared across zones (module docstring).

    ``blocks``: the observation's per-zone blocks (3 + K); ``extra``: the values after them (the time of
    day with time bins), given to every zone."""

    def __init__(self, ctx: dict[str, np.ndarray], blocks: int, extra: int = 0, hidden: int = 32, embed: int = 16,
                 activation: str = "relu"):
        super().__init__()
        self.activation = activation
        self.act = {"tanh": tanh, "relu": torch.relu}[activation]
        nbr = torch.as_tensor(ctx["nbr"], dtype=torch.long)
        self.n_nodes, k = nbr.shape
        self.n_choices = k + 1
        self.blocks, self.extra = blocks, extra
        self.obs_dim = self.n_nodes * blocks + extra
        self.register_buffer("nbr", nbr, persistent=False)
        # mean over Neighbor(i) as a product: A[i, j] = 1 / k for j in Neighbor(i) (cheaper than a gather)
        mean = torch.zeros(self.n_nodes, self.n_nodes)
        mean.scatter_(1, nbr, 1.0 / k)
        self.register_buffer("nbr_mean", mean, persistent=False)
        self.register_buffer("dnorm", torch.as_tensor(ctx["dnorm"], dtype=torch.float32), persistent=False)
        self.register_buffer("static", torch.as_tensor(ctx["static"], dtype=torch.float32), persistent=False)
        inputs = 3 * blocks + self.static.shape[1] + extra
        self.enc1, self.enc2 = nn.Linear(inputs, hidden), nn.Linear(hidden, hidden)
        self.embed = embed
        # one product for every head of an embedding: [query | key | keep | reach | value]
        self.head = nn.Linear(hidden, 2 * embed + 3)
        with torch.no_grad():  # a near-uniform first policy, as the mlp's scaled output layer
            self.head.weight[: 2 * embed].mul_(0.1)
            self.head.weight[2 * embed : 2 * embed + 2].mul_(0.01)
            self.head.bias[: 2 * embed + 2].zero_()

    def prepare(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, n, 3 F + 2 + extra) zone inputs: own features, the neighbours' mean, all zones' mean, demand,
        time. They depend on the observation only, so an update computes them once for its whole batch."""
        n, F = self.n_nodes, self.blocks
        B = obs.shape[0]
        own = obs[:, : n * F].view(B, F, n).transpose(1, 2)
        parts = [own, torch.matmul(self.nbr_mean, own), own.mean(1, keepdim=True).expand(B, n, F),
                 self.static.expand(B, n, -1)]
        if self.extra:
            parts.append(obs[:, n * F:].unsqueeze(1).expand(B, n, self.extra))
        return torch.cat(parts, dim=-1)

    def heads(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(logits (B, n, k + 1), value (B,)) of prepared zone inputs."""
        h = self.act(self.enc2(self.act(self.enc1(z))))
        q, key, keep, reach, value = self.head(h).split([self.embed, self.embed, 1, 1, 1], dim=-1)
        scores = torch.matmul(q, key.transpose(1, 2))  # (B, n, n): q_i . k_j
        send = scores.gather(2, self.nbr.expand(h.shape[0], -1, -1)) + reach * self.dnorm
        return torch.cat([keep, send], dim=-1), value.sum(dim=(1, 2))


def obs_groups(architecture: str, enc) -> np.ndarray | None:
    """How the observation normaliser pools its positions (:class:`RunningMeanStd`): the shared network
    sees every zone's block on one scale (one group per block, each value after the blocks its own);
    the mlp has a statistic per position (None)."""
    if architecture != "shared":
        return None
    blocks = (3 + enc.k_intervals)
    return np.concatenate([np.repeat(np.arange(blocks), enc.n), blocks + np.arange(enc.time_features)])


def make_agent(architecture: str, enc, hidden: int, layers: int, zone_hidden: int = 32, zone_embed: int = 16,
               activation: str = "relu"):
    """The agent of ``ppo.architecture`` for an encoding (:class:`sim.env.Encoding`)."""
    choices = int(enc.single_action_space.nvec[0])
    if architecture == "mlp":
        return Agent(enc.obs_dim, enc.n, choices, hidden, layers)
    if architecture == "shared":
        return SharedAgent(zone_context(enc), 3 + enc.k_intervals, enc.time_features, zone_hidden, zone_embed,
                           activation)
    raise ValueError(f"unknown architecture {architecture!r}")
