"""PPO: a trained agent (paper Section 4) behind the policy interface, acting greedily.

The agent is trained by the ``train`` stage (:mod:`sim.train`) for one fleet
size and training seed at a time; the policy for fleet m and seed s is read from
``<models_dir>/ppo/fleet_<m>/seed_<s>/policy.pt`` (``PolicyConfig.models_dir``,
``PolicyConfig.seed``; :mod:`common.contracts.training`). At
each decision it encodes the state as :class:`sim.env.Encoding` does in
training (with time bins, the clock time and t / T of the training horizon too),
takes each node's most likely action, and turns the actions into y. A policy
whose input size is not the scenario's observation (trained with time bins and
used without, or the other way round) is a one-line error on loading.
torch is imported only when a PPO policy is built, so listing the policies
stays cheap.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from common.contracts import training as contract
from common.errors import UserError
from sim.policies.base import Policy, PolicyConfig


def policy_path(models_dir: str | Path, fleet: int, seed: int) -> Path:
    """The train stage's ``policy.pt`` of (fleet, seed) under a models folder (``models``)."""
    return contract.policy_path(fleet, seed, Path(models_dir) / contract.MODELS.name)


class PPO(Policy):
    """A trained agent; greedy actions through the training encoding."""

    name = "PPO"
    color = "#c0392b"
    learned = True

    def __init__(self, scenario, config: PolicyConfig):
        if config.seed is None:
            raise UserError("PPO: which training seed's policy to load is not given (PolicyConfig.seed)")
        path = policy_path(config.models_dir, scenario.fleet, config.seed)
        self._load(path, scenario)
        self._check_trained_for(path, scenario, config)

    def _check_trained_for(self, path: Path, scenario, config: PolicyConfig) -> None:
        """The evaluation's policy of a fleet must have been trained at that fleet, on this demand model, with
        this run's encoding (what its observations and actions mean) and alpha."""
        from sim.ppo.checkpoint import scenario_digest

        if self.settings["fleet"] != scenario.fleet:
            raise UserError(f"{path}: trained at fleet {self.settings['fleet']}, not {scenario.fleet} "
                            f"(retrain it: dvc repro train)")
        if self.settings["scenario"] != scenario_digest(scenario):
            raise UserError(f"{path}: trained on another demand model or network than this evaluation's "
                            f"(retrain it: dvc repro train)")
        sim, spec = config.sim, self.settings["spec"]
        run = {"neighbors": sim.neighbors, "dispatch_ratio": sim.dispatch_ratio_for(scenario.fleet),
               "obs_due_intervals": sim.obs_due_intervals, "rebalance_interval": sim.rebalance_interval}
        if config.alpha is not None:
            run["alpha"] = config.alpha
        differ = [f"{k} {spec.get(k)!r} (this run: {v!r})" for k, v in run.items() if spec.get(k) != v]
        if differ:
            raise UserError(f"{path}: trained with {', '.join(differ)} (retrain it: dvc repro train)")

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
        from sim.ppo.agent import RunningMeanStd, make_agent, obs_groups
        from sim.ppo.checkpoint import POLICY_FORMAT, load
        from sim.env import Encoding

        if not path.exists():
            raise UserError(f"{path}: no trained PPO policy for fleet {scenario.fleet} at this seed "
                            f"(run the train stage)")
        blob = load(path)
        if blob.get("format") != POLICY_FORMAT:
            raise UserError(f"{path}: a policy file of format {blob.get('format')}, this version reads format "
                            f"{POLICY_FORMAT}: retrain it (dvc repro train)")
        settings = json.loads(blob["settings"])
        self.settings = settings
        if list(settings["zones"]) != list(scenario.zone_ids):
            raise UserError(f"{path}: trained on zones {settings['zones']}, not this scenario's zones")
        spec, cfg = settings["spec"], settings["config"]
        enc = Encoding(scenario, spec["alpha"], spec["neighbors"], spec["dispatch_ratio"], spec["obs_due_intervals"],
                       spec["rebalance_interval"], spec["evmt_unit"], spec["queue_weights"],
                       horizon_s=spec["horizon_s"])
        _check_observation(path, blob, settings, enc)
        agent = make_agent(cfg["architecture"], enc, cfg["hidden"], cfg["layers"], cfg["zone_hidden"],
                           cfg["zone_embed"])
        agent.load_state_dict(blob["agent"])
        rms = None
        if blob["obs_rms"]:
            rms = RunningMeanStd((enc.obs_dim,), obs_groups(cfg["architecture"], enc))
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
        self.config = None  # a trained agent carries its own settings (its encoding's k and K)
        self.n = encoding.n
        self.nbr = encoding.nbr
        self.due_intervals = encoding.k_intervals

    def actions(self, p, v, due, in_transit, t=None) -> np.ndarray:
        import torch

        from sim.ppo.agent import normalize_obs

        obs = normalize_obs(self.enc.observe_arrays(p, v, due, in_transit, t), self.obs_rms)
        with torch.no_grad():
            return self.agent.greedy(torch.from_numpy(obs)).numpy()

    def play(self, sim, clip: bool = False) -> bool:
        """Play a whole batch of episodes greedily in compiled code (:mod:`sim.ppo.rollout`), when they
        all start at step 0; False (nothing done) otherwise."""
        if (sim.t != 0).any():
            return False
        from sim.ppo.rollout import play_loaded

        play_loaded(sim, self.enc, self.agent, self.obs_rms, None, learn=False, greedy=True)
        return True

    def decide_batch(self, db) -> np.ndarray:
        a = self.actions(db.p, db.v, db.due, db.in_transit, db.t)
        y = self.enc.actions_to_y(a, db.v)
        if db.active is not None:
            y[~db.active] = 0
        return y

    def decide(self, d) -> np.ndarray:
        a = self.actions(d.p[None], d.v[None], d.due[None], d.in_transit[None], np.array([d.t]))
        return self.enc.actions_to_y(a, d.v[None])[0]


def _check_observation(path: Path, blob: dict, settings: dict, enc) -> None:
    """A one-line UserError where the policy's input is not this scenario's observation (e.g. time bins).

    ``settings["bins"]`` (recorded for a multi-bin model) says why.
    """
    trained = int(blob["obs_dim"])
    if trained == enc.obs_dim:
        return
    from sim.scenario import bins_text

    was = bins_text(tuple(tuple(b) for b in settings.get("bins", ())))
    raise UserError(f"{path}: trained on observations of {trained} values (demand model of {was}), but this "
                    f"demand model gives {enc.obs_dim} ({enc.describe()}): retrain the policy on this model")
