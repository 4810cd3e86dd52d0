"""The PPO agent's networks and observation normaliser, and loading a trained one.

Separate policy and value networks (two tanh layers of 256 units each, as the
paper's Section 5.3), initialised by PyTorch's default uniform (as the paper),
except the policy's output layer, scaled down so that the first policy is near
uniform. The policy has one categorical head of k + 1 choices per node (keep,
or send to one of the k nearest neighbours; see :class:`sim.env.Encoding`).
Observations are normalised by a running mean and variance whose state is
saved with the weights. Checkpoints hold only tensors and plain values and load
with ``torch.load(..., weights_only=True)``.

Used by training (:mod:`sim.train`) and by the trained policy
(:mod:`sim.policies.ppo`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import nn


# ------------------------------------------------------------------ normalisers
class RunningMeanStd:
    """Running mean and variance (Chan et al. parallel update), as tensors for checkpoints."""

    def __init__(self, shape: tuple[int, ...] = ()):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        b_mean, b_var, b_count = x.mean(axis=0), x.var(axis=0), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean = np.asarray(self.mean + delta * b_count / total)
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.var = np.asarray(m2 / total)
        self.count = total

    def state(self) -> dict:
        return {"mean": torch.from_numpy(self.mean.copy()), "var": torch.from_numpy(self.var.copy()),
                "count": float(self.count)}

    def load(self, state: dict) -> None:
        self.mean = state["mean"].numpy().astype(np.float64)
        self.var = state["var"].numpy().astype(np.float64)
        self.count = float(state["count"])


def normalize_obs(obs: np.ndarray, rms: RunningMeanStd | None) -> np.ndarray:
    if rms is None:
        return obs.astype(np.float32)
    return np.clip((obs - rms.mean) / np.sqrt(rms.var + 1e-8), -10.0, 10.0).astype(np.float32)


# ------------------------------------------------------------------------ agent
def _mlp(sizes: list[int], out_scale: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1]):
        layers += [nn.Linear(a, b), nn.Tanh()]
    last = nn.Linear(sizes[-2], sizes[-1])
    with torch.no_grad():
        last.weight.mul_(out_scale)
        last.bias.zero_()
    return nn.Sequential(*layers, last)


class Agent(nn.Module):
    """Separate policy and value networks; the policy outputs n categorical heads of C choices."""

    def __init__(self, obs_dim: int, n_nodes: int, n_choices: int, hidden: int = 256, layers: int = 2):
        super().__init__()
        self.n_nodes, self.n_choices = n_nodes, n_choices
        self.actor = _mlp([obs_dim] + [hidden] * layers + [n_nodes * n_choices], out_scale=0.01)
        self.critic = _mlp([obs_dim] + [hidden] * layers + [1], out_scale=1.0)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs).view(-1, self.n_nodes, self.n_choices)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)

    def act(self, obs: torch.Tensor, action: torch.Tensor | None = None, generator: torch.Generator | None = None,
            entropy_grad: bool = True):
        """(action, log-prob, entropy, value); samples when ``action`` is None.

        ``entropy_grad=False`` detaches the entropy: it is still reported, but the backward pass
        skips it (the update's loss weighs it by ``ent_coef``, 0 by default, so the gradient is the same).
        """
        logp_all = torch.log_softmax(self.logits(obs), dim=-1)
        if action is None:
            action = self._sample(logp_all, generator)
        logp = logp_all.gather(-1, action.unsqueeze(-1)).squeeze(-1).sum(-1)
        p = logp_all if entropy_grad else logp_all.detach()
        entropy = -(p.exp() * p).sum(-1).sum(-1)
        return action, logp, entropy, self.value(obs)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None):
        """(action, log-prob, value) of a sampled action: :meth:`act` without the entropy, which a
        rollout step does not use (the same random draws and values, slightly less time per decision)."""
        logp_all = torch.log_softmax(self.logits(obs), dim=-1)
        action = self._sample(logp_all, generator)
        return action, logp_all.gather(-1, action.unsqueeze(-1)).squeeze(-1).sum(-1), self.value(obs)

    def _sample(self, logp_all: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        # Inverse-CDF sampling with the run's own generator (torch.multinomial draws differently).
        u = torch.rand(logp_all.shape[:-1], generator=generator)
        cdf = logp_all.exp().cumsum(-1)
        return torch.searchsorted(cdf, u.unsqueeze(-1)).squeeze(-1).clamp_(max=self.n_choices - 1)

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        return self.logits(obs).argmax(-1)



def save_checkpoint(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)
