"""PPO: a trained agent (paper Section 4) behind the policy interface, acting greedily.

The agent is trained by the ``train`` stage (:mod:`sim.train`) for one fleet
size and training seed at a time; the policy for fleet m and seed s is read from
``<models_dir>/ppo/fleet_<m>/seed_<s>/policy.pt`` (``PolicyConfig.models_dir``,
``PolicyConfig.seed``). At
each decision it encodes the state as :class:`sim.env.Encoding` does in
training, takes each node's most likely action, and turns the actions into y.
torch is imported only when a PPO policy is built, so listing the policies
stays cheap.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from common.errors import UserError
from sim.policies.base import Policy, PolicyConfig


def run_dir(root: str | Path, fleet: int, seed: int) -> Path:
    """The folder of the training run of (fleet, seed) under ``root`` (models/ppo, or an alpha's)."""
    return Path(root) / f"fleet_{fleet}" / f"seed_{seed}"


def policy_path(models_dir: str | Path, fleet: int, seed: int = 0) -> Path:
    return run_dir(Path(models_dir) / "ppo", fleet, seed) / "policy.pt"


class PPO(Policy):
    """A trained agent; greedy actions through the training encoding."""

    name = "PPO"
    color = "#c0392b"
    learned = True

    def __init__(self, scenario, config: PolicyConfig | None = None):
        config = config or PolicyConfig()
        self._load(policy_path(config.models_dir, scenario.fleet, config.seed), scenario)

    @classmethod
    def load(cls, path: str | Path, scenario) -> PPO:
        """The policy saved at ``path`` (a ``policy.pt``), for ``scenario``."""
        self = cls.__new__(cls)
        self._load(Path(path), scenario)
        return self

    @classmethod
    def from_agent(cls, agent, obs_rms, encoding) -> PPO:
        """The greedy policy of an agent in training (checkpoint validation)."""
        self = cls.__new__(cls)
        self._setup(agent, obs_rms, encoding)
        return self

    def _load(self, path: Path, scenario) -> None:
        from sim.agent import Agent, RunningMeanStd, load_checkpoint
        from sim.env import Encoding

        if not path.exists():
            raise UserError(f"{path}: no trained PPO policy for fleet {scenario.fleet} at this seed "
                            f"(run the train stage)")
        blob = load_checkpoint(path)
        settings = json.loads(blob["settings"])
        if list(settings["zones"]) != list(scenario.zone_ids):
            raise UserError(f"{path}: trained on zones {settings['zones']}, not this scenario's zones")
        spec, cfg = settings["spec"], settings["config"]
        enc = Encoding(scenario, spec["alpha"], spec["neighbors"], spec["dispatch_ratio"], spec["obs_due_intervals"],
                       spec["rebalance_interval"], spec["evmt_unit"], spec["queue_weights"])
        agent = Agent(enc.obs_dim, enc.n, int(enc.single_action_space.nvec[0]), cfg["hidden"], cfg["layers"])
        agent.load_state_dict(blob["agent"])
        rms = None
        if blob["obs_rms"]:
            rms = RunningMeanStd((enc.obs_dim,))
            rms.load(blob["obs_rms"])
        self._setup(agent, rms, enc)

    def _setup(self, agent, obs_rms, encoding) -> None:
        import torch

        # One thread, as in training: the greedy actions then do not depend on the core count
        # (a matmul split across threads may round differently and flip a near-tie).
        torch.set_num_threads(1)
        self.agent = agent.eval()
        self.obs_rms = obs_rms
        self.enc = encoding
        self.scenario = encoding.scenario
        self.config = PolicyConfig(neighbors=encoding.nbr.shape[1], due_intervals=encoding.k_intervals)
        self.n = encoding.n
        self.nbr = encoding.nbr
        self.due_intervals = encoding.k_intervals

    def actions(self, p, v, due, in_transit) -> np.ndarray:
        import torch

        from sim.agent import normalize_obs

        obs = normalize_obs(self.enc.observe_arrays(p, v, due, in_transit), self.obs_rms)
        with torch.no_grad():
            return self.agent.greedy(torch.from_numpy(obs)).numpy()

    def decide_batch(self, db) -> np.ndarray:
        a = self.actions(db.p, db.v, db.due, db.in_transit)
        y = self.enc.actions_to_y(a, db.v)
        if db.active is not None:
            y[~db.active] = 0
        return y

    def decide(self, d) -> np.ndarray:
        a = self.actions(d.p[None], d.v[None], d.due[None], d.in_transit[None])
        return self.enc.actions_to_y(a, d.v[None])[0]
