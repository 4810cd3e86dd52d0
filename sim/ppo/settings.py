"""One training run's settings, all explicit: the algorithm's (:class:`PPOConfig`) and the env's (:class:`EnvSpec`).

Both are built from the params (:func:`config_for`, :func:`spec_for`) and nowhere else; they are
what ``config.json`` records and what a run's digest is computed from (:mod:`sim.ppo.checkpoint`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from common.errors import UserError
from sim.objective import Objective


@dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters and budget of one training run (the ``ppo`` params, resolved for its fleet)."""

    iterations: int
    episodes_per_iteration: int
    epochs: int
    minibatch: int
    lr: float
    anneal_lr: bool
    gamma: float
    gae_lambda: float
    clip_coef: float
    clip_value: bool
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    architecture: str  # mlp (the paper's) | shared (one network for every zone, sim.ppo.agent)
    hidden: int
    layers: int
    zone_hidden: int
    zone_embed: int
    norm_obs: bool
    norm_reward: bool
    checkpoint_every: int
    validation_episodes: int
    validation_seed: int
    device: str = "cpu"  # where the gradient steps run (resolved from ppo.device, see resolve_device)
    reward_memory: int | None = None  # iterations the reward scale remembers; None: the whole run

    def record(self) -> dict:
        """The settings as a run records them: ``reward_memory`` only when set, so that runs without it keep
        the settings (and digests) of the runs written before it existed."""
        out = dataclasses.asdict(self)
        if out["reward_memory"] is None:
            del out["reward_memory"]
        return out


def resolve_device(device: str) -> str:
    """``ppo.device``: auto is cuda when PyTorch sees a GPU, else cpu; cuda without one is an error."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise UserError("ppo.device: cuda, but PyTorch sees no GPU (this torch build: "
                        f"{torch.__version__}); expected auto or cpu")
    return device


def config_for(ppo, vehicles: int, iterations: int | None = None, device: str | None = None) -> PPOConfig:
    """The explicit settings of a run at a fleet of ``vehicles``: ``ppo`` (the params section, its profile
    applied here), its iterations for that fleet unless ``iterations`` (the sweep's budgets) is given,
    and the device (``device``, else ``ppo.device`` resolved)."""
    ppo = ppo.resolved()
    values = {f.name: getattr(ppo, f.name) for f in dataclasses.fields(PPOConfig) if f.name not in ("iterations",
                                                                                                      "device")}
    return PPOConfig(iterations=ppo.iterations_for(vehicles) if iterations is None else iterations,
                     device=device or resolve_device(ppo.device), **values)


@dataclass
class EnvSpec:
    """What the env needs besides the scenario (from the ``sim`` and ``reward`` params and ``alpha``)."""

    alpha: float
    neighbors: int | str
    dispatch_ratio: float
    rebalance_interval: int
    horizon_s: int
    obs_due_intervals: int
    evmt_unit: str
    queue_weights: str
    patience_s: float | None = None  # sim.patience_s: mean patience (s); None: passengers never leave
    abandon_weight: float = 0.0  # reward.abandon_weight: reward lost per rider who leaves unserved

    def kwargs(self) -> dict:
        out = dataclasses.asdict(self)
        # The patience fields only when set, so that the settings of a run without patience (its digest,
        # its logged params) are those of checkpoints and logs written without these fields.
        for key, unset in (("patience_s", None), ("abandon_weight", 0.0)):
            if out[key] == unset:
                del out[key]
        return out

    def objective(self, scenario) -> Objective:
        return Objective.for_scenario(scenario, self.alpha, self.rebalance_interval, self.evmt_unit,
                                      self.queue_weights, self.abandon_weight)


def spec_for(params, vehicles: int, alpha: float | None = None) -> EnvSpec:
    """The env of a run at a fleet of ``vehicles`` and ``alpha`` (default: the top-level alpha)."""
    s, r = params.sim, params.reward
    return EnvSpec(alpha=params.alpha if alpha is None else alpha, neighbors=s.neighbors,
                   dispatch_ratio=s.dispatch_ratio_for(vehicles), rebalance_interval=s.rebalance_interval,
                   horizon_s=s.horizon_s, obs_due_intervals=s.obs_due_intervals, evmt_unit=r.evmt_unit,
                   queue_weights=r.queue_weights, patience_s=s.patience_s, abandon_weight=r.abandon_weight)
