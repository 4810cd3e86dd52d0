"""Stage ``train``: PPO for the rebalancing SMDP (paper Section 4), CleanRL-style.

The agent (:mod:`sim.agent`) sees the observation of :class:`sim.env.Encoding`
and chooses, for every node i, one of itself (keep) or its k nearest
neighbours; the env sends floor(dpr * spare_i) vehicles there. Reward per
decision is the paper's -sum_i p_i - alpha * EVMT (:mod:`sim.objective`).

Algorithm (Schulman et al. 2017, as the paper's Algorithm 1), with the usual
details that make it work:

* rollouts of whole episodes: each iteration runs ``episodes_per_iteration``
  fresh episodes of ``sim.horizon_s`` in the batched vector env (10 hours: 360
  decisions each; a day of time bins, e.g. 16 hours: 576, the observation then
  carrying the time of day, :class:`sim.env.Encoding`), with
  seeds derived from ``seed`` and the iteration number, so a run resumed from a
  checkpoint continues exactly as if it had not stopped;
* generalised advantage estimation (gamma, lambda) with the value of the final
  observation bootstrapped at the horizon: the episode is *truncated* there,
  not terminated (the SMDP has no terminal state), see :func:`gae`;
* the clipped surrogate, a (clipped) value loss, Adam, global gradient-norm
  clipping, optional linear learning-rate annealing; the entropy bonus is
  there but off (``ent_coef`` = 0): the paper names none, and the near-uniform
  first policy explores enough;
* observation normalisation by running mean and variance, and reward scaling by
  the running standard deviation of the discounted return (rewards span five
  orders of magnitude across the paper's alpha from 0.01 to 1000);
* every ``checkpoint_every`` iterations the greedy policy is evaluated on
  validation episodes (seeds apart from the test seeds) against MaxWeight on the
  same passengers; the policy with the lowest validation cost
  (:meth:`sim.objective.Objective.episode_cost`, the negated episode return) is kept.

Settings. ``ppo.profile`` names a set of values; :func:`resolve_config` turns
it, with the non-null overrides in the ``ppo`` section, into one
:class:`PPOConfig` of explicit values, the only place settings come from. The
resolved settings are written beside the model (``config.json``) and logged
with DVCLive as params. Profiles: ``paper`` is the paper's Table 3 (2,000
iterations of about 4,000 decisions, rounded to 11 whole episodes = 3,960; 30
epochs; minibatch 128; Adam 3e-4; gamma 0.99; 2 x 256 tanh); ``default`` is
800 iterations of 2 epochs (10 to 12 minutes per policy, two trained at a time on 2 cores; the
sweep's policies 400 from scratch and 100 per fine-tuning, :data:`SWEEP_ITERATIONS`); ``smoke`` is
for tests. A run may start from a trained policy (``init``, a warm start: :func:`train`).

Stage ``train`` (``python -m sim.train``): ``ppo.seeds`` policies per fleet in
``eval.fleets`` at the top-level ``alpha``, training seeds ``seed``, ``seed + 1``, ...,
into ``models/ppo/fleet_<m>/seed_<s>/`` (``policy.pt``, the kept policy;
``checkpoint.pt``, the resumable state; ``config.json``, the resolved settings),
training curves logged with DVCLive into ``dvclive/train/fleet_<m>/seed_<s>/``.
The (fleet, seed) runs are Ray tasks, ``ray.workers`` at a time (:mod:`sim.fanout`).
A killed run, or a task whose worker died, resumes from its last checkpoint.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from common.errors import UserError, run_main
from common.io import dumps_json
from sim import seeds
from sim.agent import Agent, RunningMeanStd, load_checkpoint, normalize_obs, save_checkpoint
from sim.objective import Objective
from sim.policies.ppo import run_dir
from sim.schema import per_fleet

#: Values every profile shares. gamma and the 2 x 256 tanh networks are the paper's (Section 5.3,
#: Table 3); the rest are CleanRL's PPO defaults, except ent_coef (see the module docstring).
COMMON: dict = dict(
    anneal_lr=False, gamma=0.99, gae_lambda=0.95, clip_coef=0.2, clip_value=True, ent_coef=0.0, vf_coef=0.5,
    max_grad_norm=0.5, hidden=256, layers=2, norm_obs=True, norm_reward=True, validation_episodes=4,
    validation_seed=10_000,  # validation passengers: seeds far from the test episodes' 0..N-1
    device="cpu",  # where the gradient steps run (resolved from ppo.device, see resolve_device)
)

PROFILES: dict[str, dict] = {
    # The paper's Table 3: 2,000 iterations of ~4,000 decisions (11 whole episodes), 30 epochs, minibatch 128.
    "paper": dict(iterations=2000, episodes_per_iteration=11, epochs=30, minibatch=128, lr=3e-4,
                  checkpoint_every=20),
    # 10-12 minutes per policy, two at once on 2 cores (2.3M decisions): fewer epochs with a larger step learn
    # more per second of CPU than the paper's 30 epochs at 3e-4. Two epochs, not four: the update was
    # 57% of an iteration, and at fleet 1,000 (alpha 10, seeds 0 and 1) two epochs gave test waits
    # 0.475 / 0.432 min for 12,653 / 12,129 mi in 270 s, where four gave 0.533 / 0.493 min for
    # 13,322 / 13,439 mi in 440 s (linear lr annealing on top: 0.394 / 0.585 min, not adopted).
    # 800 iterations: at fleet 1,000 PPO needs them to beat MaxWeight on wait as well as on EVMT
    # (three seeds: paired difference in total wait -6,849 min [-11,459, -2,122] at 800 iterations,
    # -3,381 [-7,474, +48] at 600, +2,129 [-221, +4,898] at 400). Some fleets stop sooner
    # (FLEET_ITERATIONS).
    "default": dict(iterations=800, episodes_per_iteration=8, epochs=2, minibatch=256, lr=1e-3,
                    checkpoint_every=10),
    # For tests: seconds, not minutes.
    "smoke": dict(iterations=2, episodes_per_iteration=2, epochs=1, minibatch=128, lr=1e-3, hidden=32,
                  checkpoint_every=1, validation_episodes=1),
}

#: The sweep's iterations per policy by profile: (from scratch, fine-tuning the train stage's policy),
#: when ``ppo.sweep.iterations`` and ``ppo.sweep.warm_iterations`` are null (a profile not named here:
#: its own iterations, and a quarter of them). The default run's sweep policies from scratch get half
#: the main policies' 800 (their trade-off is within a factor of 2 of the paper's at alpha >= 10 with
#: 400, and 800 would add a quarter of an hour to the run). A fine-tuning gets 100: at fleet 1,000 the
#: main policy fine-tuned 100 iterations to alpha = 0.01 / 0.1 / 1 waited 0.376 / 0.467 / 0.318 times
#: as long as MaxWeight (the paper's 0.37 / 0.53 / 0.62), in a quarter of the time from scratch.
SWEEP_ITERATIONS: dict[str, tuple[int, int]] = {"default": (400, 100)}

#: A profile's budgets for particular fleets, as ``eval.fleets`` writes them (the others: the profile's
#: ``iterations``), so that its runs fit their time. Training is one run whatever its length (the
#: learning rate is not annealed), so a smaller budget stops the same run earlier. The default run's
#: fleets: at 1,000 vehicles seed 0 kept iteration 640 of 800 and seed 1 670 of 700 (800 of 800); at
#: 600, 300 iterations already wait 0.57 of MaxWeight's time (README, "Results"); with both, two seeds
#: train in about 11 minutes on 2 cores.
FLEET_ITERATIONS: dict[str, dict[int | str, int]] = {"default": {1000: 700, 600: 300}}
#: The sweep's budgets (from scratch, fine-tuning) for particular fleets, as :data:`FLEET_ITERATIONS`.
#: "1.25x" is the whole network's run (``fit.top_zones: all``; README, "The whole network"), which has
#: to fit 45 minutes with its main policies' 800 iterations, each about twice as long as a 20-zone one.
SWEEP_FLEET_ITERATIONS: dict[str, dict[int | str, tuple[int, int]]] = {"default": {"1.25x": (150, 50)}}

#: The ``ppo`` params keys that override a profile's value when not null.
OVERRIDABLE = ("iterations", "episodes_per_iteration", "epochs", "minibatch", "lr", "checkpoint_every",
               "validation_episodes")


@dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters of one training run, all explicit (built by :func:`resolve_config`)."""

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
    hidden: int
    layers: int
    norm_obs: bool
    norm_reward: bool
    checkpoint_every: int
    validation_episodes: int
    validation_seed: int
    device: str = "cpu"

    @classmethod
    def from_profile(cls, profile: str, **overrides) -> "PPOConfig":
        """The profile's values, then ``overrides`` that are not None."""
        if profile not in PROFILES:
            raise UserError(f"ppo.profile: unknown profile {profile!r}; expected one of {', '.join(PROFILES)}")
        values = {**COMMON, **PROFILES[profile], **{k: v for k, v in overrides.items() if v is not None}}
        return cls(**values)


# -------------------------------------------------------------------------- GAE
def gae(
    rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray, ended: np.ndarray,
    gamma: float, lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimates and returns for (T, B) rollouts.

    ``next_values[t]`` is V of the state reached after step t: for a step that
    ends an episode by truncation it is V(final observation), the bootstrap;
    ``terminated`` steps bootstrap nothing; ``ended`` (terminated or truncated)
    stops the advantage from flowing across the episode boundary.

        delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t
        A_t     = delta_t + gamma * lam * (1 - ended_t) * A_{t+1}
    """
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1:], np.float64)
    for t in range(T - 1, -1, -1):
        delta = rewards[t] + gamma * (1.0 - terminated[t]) * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - ended[t]) * last
        adv[t] = last
    return adv, adv + values


# ------------------------------------------------------------------- training
@dataclass
class EnvSpec:
    """What the env needs besides the scenario (from the ``sim`` params and ``alpha``)."""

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
        # The patience fields only when set: a run without them keeps its settings, digest and logged params.
        for key, default in (("patience_s", None), ("abandon_weight", 0.0)):
            if out[key] == default:
                del out[key]
        return out

    def objective(self, scenario) -> Objective:
        return Objective.for_scenario(scenario, self.alpha, self.rebalance_interval, self.evmt_unit,
                                      self.queue_weights, self.abandon_weight)


def iteration_seed(seed: int, iteration: int) -> int:
    """Seed of the episodes of one training iteration (independent of the test seeds)."""
    return int(np.random.SeedSequence([seed, 7919, iteration]).generate_state(1)[0])


def _validation(scenario, spec: EnvSpec, episodes: int, seed: int):
    from sim.arrivals import episode_seed_sequence, sample_episode

    # With the training's patience: checkpoints are chosen on the riders the policy is trained for.
    return [sample_episode(scenario, spec.horizon_s, episode_seed_sequence(seed, e), spec.patience_s)
            for e in range(episodes)]


def _log_row(live, row: dict) -> None:
    for k, v in row.items():
        live.log_metric(k, v)
    live.next_step()


def _run_policy(scenario, policy, arrivals, spec: EnvSpec) -> dict:
    from sim.runner import run_episodes

    objective = spec.objective(scenario)
    res = run_episodes(scenario, policy, arrivals, spec.horizon_s, spec.rebalance_interval,
                       due_intervals=spec.obs_due_intervals, queue_weights=objective.queue_weights)
    wait = float(np.mean([r.total_wait_min for r in res]))
    evmt = float(np.mean([r.evmt_miles for r in res]))
    cost_wait_s = float(np.mean([r.weighted_wait_s for r in res])) if objective.weighted else wait * 60.0
    abandoned = float(np.mean([r.abandoned for r in res]))
    return {
        "avg_wait_min": float(np.mean([r.avg_wait_min for r in res])),
        "total_wait_min": wait,
        "evmt_miles": evmt,
        "cost": objective.episode_cost(cost_wait_s, evmt, abandoned),
    }


def scenario_digest(scenario) -> str:
    """Fingerprint of the demand and network a policy is trained on (lambda_ij, t_ij, d_ij; with time
    bins also each bin's lambda_ij(b) and the bins: a one-bin model keeps the digest it always had)."""
    h = hashlib.sha256()
    for a in (scenario.lam, scenario.tt, scenario.dist):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    if scenario.n_bins > 1:
        h.update(np.ascontiguousarray(scenario.bin_lam, dtype=np.float64).tobytes())
        h.update(np.array(scenario.bins, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def run_settings(scenario, spec: EnvSpec, config: PPOConfig, seed: int, init: dict | None = None) -> tuple[dict, str]:
    """Everything that determines a training run, and its digest (checkpoints resume only on a match).

    With time bins the settings also record the bins and the observation size the policy is
    trained on (:mod:`sim.policies.ppo` refuses a model whose observation differs); a one-bin model
    records neither, so its settings, digest and ``config.json`` keep their bytes. A warm-started
    run also records its starting policy (:func:`load_init`); a run from scratch does not.
    """
    settings = {"config": dataclasses.asdict(config), "spec": spec.kwargs(), "seed": seed, "fleet": scenario.fleet,
                "zones": list(scenario.zone_ids), "scenario": scenario_digest(scenario)}
    if init is not None:
        settings["init"] = init
    if scenario.n_bins > 1:
        from sim.env import TIME_FEATURES

        settings["bins"] = [[int(a), int(b)] for a, b in scenario.bins]
        settings["obs_dim"] = scenario.n * (3 + spec.obs_due_intervals) + TIME_FEATURES
    return settings, hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def load_init(path: Path, scenario) -> tuple[dict, dict]:
    """A trained ``policy.pt`` to start from, and what the run's settings record of it: the
    iteration it was kept at and a fingerprint of its weights and observation normaliser (so a
    retrained starting policy restarts the runs warm-started from it)."""
    from sim.agent import load_checkpoint

    if not path.exists():
        raise UserError(f"{path}: no trained PPO policy to warm-start from (run the train stage first)")
    blob = load_checkpoint(path)
    zones = json.loads(blob["settings"])["zones"]
    if list(zones) != list(scenario.zone_ids):
        raise UserError(f"{path}: trained on zones {zones}, not this scenario's {list(scenario.zone_ids)}")
    h = hashlib.sha256()
    for part in (blob["agent"], blob["obs_rms"]):
        for key in sorted(part):
            value = part[key]
            h.update(key.encode())
            h.update(value.numpy().tobytes() if torch.is_tensor(value) else repr(value).encode())
    return blob, {"iteration": int(blob["iteration"]), "weights": h.hexdigest()[:16]}


def train(
    scenario, spec: EnvSpec, config: PPOConfig, out_dir: Path, seed: int, *, init: Path | None = None,
    live=None, log=print, stop_after: int | None = None,
) -> dict:
    """Train one policy; resume from ``out_dir/checkpoint.pt`` when its settings match.

    ``init``: a trained ``policy.pt`` whose weights and observation normaliser a fresh run starts
    from (a warm start, e.g. the sweep's fine-tuning of the train stage's policy to another alpha);
    the optimiser and the reward scaling start afresh, since the reward's scale changes with alpha.

    Writes ``policy.pt`` (the kept policy), ``checkpoint.pt`` (resumable state)
    and, when the run is complete, ``summary.json`` (iterations, decisions, wall
    times: the one output that differs between identical runs). ``stop_after``
    ends the call after that many iterations (tests use it to simulate a kill).
    """
    from sim.env import RebalanceVectorEnv
    from sim.policies import PolicyConfig
    from sim.policies.maxweight import MaxWeight
    from sim.policies.ppo import PPO

    torch.set_num_threads(1)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = RebalanceVectorEnv(config.episodes_per_iteration, scenario=scenario, fleet=scenario.fleet, **spec.kwargs())
    enc = env.enc
    n, choices = enc.n, int(enc.single_action_space.nvec[0])
    T, B = spec.horizon_s // spec.rebalance_interval, config.episodes_per_iteration
    init_blob, init_record = load_init(Path(init), scenario) if init is not None else (None, None)
    settings, digest = run_settings(scenario, spec, config, seed, init_record)

    torch.manual_seed(seed)
    agent = Agent(enc.obs_dim, n, choices, config.hidden, config.layers)
    # The rollouts (one small batch per decision) run on the CPU copy ``agent``; the gradient steps on
    # ``learner``, the same network on config.device (itself on the CPU), synced after each update.
    device = torch.device(config.device)
    learner = agent if device.type == "cpu" else copy.deepcopy(agent).to(device)
    # foreach: one kernel per step for all the tensors, the same numbers as the per-tensor loop (checked
    # bit for bit), and faster on the CPU, where torch's default is the loop.
    opt = torch.optim.Adam(learner.parameters(), lr=config.lr, eps=1e-5, foreach=True)
    gen = torch.Generator().manual_seed(seed)
    obs_rms = RunningMeanStd((enc.obs_dim,)) if config.norm_obs else None
    ret_rms = RunningMeanStd(()) if config.norm_reward else None
    val_arrivals = _validation(scenario, spec, config.validation_episodes, config.validation_seed)
    baseline = _run_policy(scenario, MaxWeight(scenario, PolicyConfig(
        neighbors=spec.neighbors, interval_s=spec.rebalance_interval, due_intervals=spec.obs_due_intervals)),
        val_arrivals, spec)
    # history: every iteration's logged row, saved with the checkpoint, so that a resumed run (or one
    # rerun after it finished) rewrites its whole training log instead of depending on the old files.
    state = {"iteration": 0, "elapsed_s": 0.0, "best_cost": None, "best_iteration": None,
             "first_beat_s": None, "first_beat_iteration": None, "decisions": 0, "history": []}

    if init_blob is not None:
        try:
            agent.load_state_dict(init_blob["agent"])
        except RuntimeError as exc:
            raise UserError(f"{init}: its network does not match this run's (hidden {config.hidden}, "
                            f"layers {config.layers}, {enc.obs_dim} observations, {n} x {choices} actions)") from exc
        learner.load_state_dict(init_blob["agent"])
        if obs_rms is not None and init_blob["obs_rms"]:
            obs_rms.load(init_blob["obs_rms"])
    ckpt_path, policy_path = out_dir / "checkpoint.pt", out_dir / "policy.pt"
    if ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path)
        if ckpt.get("digest") == digest and "history" not in json.loads(ckpt["state"]):
            # Written before checkpoints held the training log: resuming would leave a log without
            # the iterations before it, so the run is redone (same settings, same weights).
            log(f"{ckpt_path} holds no training log: starting afresh")
        elif ckpt.get("digest") == digest:
            agent.load_state_dict(ckpt["agent"])
            learner.load_state_dict(ckpt["agent"])
            opt.load_state_dict(ckpt["optimizer"])
            gen.set_state(ckpt["generator"])
            if obs_rms is not None:
                obs_rms.load(ckpt["obs_rms"])
            if ret_rms is not None:
                ret_rms.load(ckpt["ret_rms"])
            state.update(json.loads(ckpt["state"]))
            log(f"resuming from {ckpt_path} at iteration {state['iteration']}")
        else:
            log(f"{ckpt_path} has other settings: starting afresh")
    if live is not None:
        for row in state["history"]:  # iterations after the checkpoint are redone, and logged then
            _log_row(live, row)

    def snapshot() -> dict:
        return {"digest": digest, "agent": agent.state_dict(), "optimizer": opt.state_dict(),
                "generator": gen.get_state(), "obs_rms": obs_rms.state() if obs_rms else {},
                "ret_rms": ret_rms.state() if ret_rms else {}, "state": json.dumps(state)}

    def policy_blob(iteration: int, val: dict) -> dict:
        return {"format": 1, "digest": digest, "settings": json.dumps(settings), "agent": agent.state_dict(),
                "obs_rms": obs_rms.state() if obs_rms else {}, "iteration": iteration,
                "validation": json.dumps(val)}

    def evaluate_now() -> dict:
        policy = PPO.from_agent(agent, obs_rms, enc)
        val = _run_policy(scenario, policy, val_arrivals, spec)
        agent.train()
        return val

    obs_buf = np.zeros((T, B, enc.obs_dim), np.float32)
    act_buf = np.zeros((T, B, n), np.int64)
    logp_buf = np.zeros((T, B), np.float32)
    val_buf = np.zeros((T, B), np.float32)
    rew_buf = np.zeros((T, B), np.float32)
    ran = 0
    while state["iteration"] < config.iterations and (stop_after is None or ran < stop_after):
        it = state["iteration"]
        t0 = time.perf_counter()
        if config.anneal_lr:
            for g in opt.param_groups:
                g["lr"] = config.lr * (1.0 - it / config.iterations)
        obs, _ = env.reset(seed=iteration_seed(seed, it))
        ret = np.zeros(B)
        ep_info = None
        for t in range(T):
            if obs_rms is not None:
                obs_rms.update(obs)
            o = normalize_obs(obs, obs_rms)
            with torch.no_grad():
                a, logp, value = agent.sample(torch.from_numpy(o), generator=gen)
            obs, reward, term, trunc, info = env.step(a.numpy())
            if ret_rms is not None:
                ret = ret * config.gamma + reward
                ret_rms.update(ret)
                reward = np.clip(reward / math.sqrt(ret_rms.var + 1e-8), -10.0, 10.0)
            obs_buf[t], act_buf[t], logp_buf[t], val_buf[t], rew_buf[t] = o, a.numpy(), logp.numpy(), value.numpy(), reward
            if trunc.any():
                final = normalize_obs(info["final_obs"], obs_rms)
                ep_info = info["episode"]
        assert ep_info is not None, "episodes must end within the iteration"
        with torch.no_grad():
            last_v = agent.value(torch.from_numpy(final)).numpy()
        next_values = np.concatenate([val_buf[1:], last_v[None]], axis=0)
        ended = np.zeros((T, B), np.float32)
        ended[-1] = 1.0  # every episode is truncated at the horizon
        adv, returns = gae(rew_buf, val_buf, next_values, np.zeros((T, B)), ended, config.gamma, config.gae_lambda)

        b_obs = torch.from_numpy(obs_buf.reshape(T * B, -1)).to(device)
        b_act = torch.from_numpy(act_buf.reshape(T * B, n)).to(device)
        b_logp = torch.from_numpy(logp_buf.reshape(-1)).to(device)
        b_adv = torch.from_numpy(adv.reshape(-1).astype(np.float32)).to(device)
        b_ret = torch.from_numpy(returns.reshape(-1).astype(np.float32)).to(device)
        b_val = torch.from_numpy(val_buf.reshape(-1)).to(device)
        stats = {"policy_loss": [], "value_loss": [], "entropy": [], "approx_kl": [], "clipfrac": []}
        for _ in range(config.epochs):
            perm = torch.randperm(T * B, generator=gen)
            for lo in range(0, T * B, config.minibatch):
                mb = perm[lo : lo + config.minibatch].to(device)
                _, new_logp, entropy, new_v = learner.act(b_obs[mb], b_act[mb], entropy_grad=config.ent_coef != 0)
                log_ratio = new_logp - b_logp[mb]
                ratio = log_ratio.exp()
                mb_adv = b_adv[mb]
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio, -mb_adv * ratio.clamp(1 - config.clip_coef, 1 + config.clip_coef)).mean()
                if config.clip_value:
                    v_clipped = b_val[mb] + (new_v - b_val[mb]).clamp(-config.clip_coef, config.clip_coef)
                    v_loss = 0.5 * torch.max((new_v - b_ret[mb]) ** 2, (v_clipped - b_ret[mb]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((new_v - b_ret[mb]) ** 2).mean()
                ent = entropy.mean()
                loss = pg_loss - config.ent_coef * ent + config.vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(learner.parameters(), config.max_grad_norm)
                opt.step()
                with torch.no_grad():
                    stats["approx_kl"].append(float(((ratio - 1) - log_ratio).mean()))
                    stats["clipfrac"].append(float(((ratio - 1.0).abs() > config.clip_coef).float().mean()))
                stats["policy_loss"].append(pg_loss.item())
                stats["value_loss"].append(v_loss.item())
                stats["entropy"].append(ent.item())
        if learner is not agent:
            agent.load_state_dict(learner.state_dict())  # the next rollouts act with the updated weights

        wall = time.perf_counter() - t0
        state["iteration"] = it + 1
        state["elapsed_s"] += wall
        state["decisions"] += T * B
        row = {k: float(np.mean(v)) for k, v in stats.items()}
        row.update({
            "episode_reward": float(np.mean(ep_info["r"])),
            "avg_wait_min": float(np.mean(ep_info["avg_wait_min"])),
            "evmt_miles": float(np.mean(ep_info["evmt_miles"])),
            "rebalance_trips": float(np.mean(ep_info["rebalance_trips"])),
            "decisions_per_s": T * B / wall,
            "elapsed_s": state["elapsed_s"],
        })
        state["history"].append(row)  # before the checkpoint below saves it (with the validation added)
        if state["iteration"] % config.checkpoint_every == 0 or state["iteration"] == config.iterations:
            val = evaluate_now()
            beats = val["total_wait_min"] < baseline["total_wait_min"] and val["evmt_miles"] < baseline["evmt_miles"]
            row.update({"val_avg_wait_min": val["avg_wait_min"], "val_evmt_miles": val["evmt_miles"],
                        "val_cost": val["cost"], "val_beats_maxweight": float(beats)})
            if beats and state["first_beat_s"] is None:
                state["first_beat_s"], state["first_beat_iteration"] = state["elapsed_s"], state["iteration"]
            if state["best_cost"] is None or val["cost"] < state["best_cost"]:
                state["best_cost"], state["best_iteration"] = val["cost"], state["iteration"]
                save_checkpoint(policy_path, policy_blob(state["iteration"], val))
            save_checkpoint(ckpt_path, snapshot())
        if live is not None:
            _log_row(live, row)
        log(f"[{scenario.fleet}] it {state['iteration']:>4}/{config.iterations} "
            f"reward {row['episode_reward']:11.1f} wait {row['avg_wait_min']:7.3f} min "
            f"EVMT {row['evmt_miles']:8.1f} mi  {row['decisions_per_s']:6.0f} dec/s"
            + (f"  val wait {row['val_avg_wait_min']:.3f} EVMT {row['val_evmt_miles']:.0f}"
               f" (MaxWeight {baseline['avg_wait_min']:.3f}, {baseline['evmt_miles']:.0f})" if "val_cost" in row else ""))
        ran += 1
    summary = {"state": {k: v for k, v in state.items() if k != "history"}, "baseline": baseline, "digest": digest, "finished": state["iteration"] >= config.iterations}
    if summary["finished"]:
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


# ------------------------------------------------------------------------ stage
def resolve_device(device: str) -> str:
    """``ppo.device``: auto is cuda when PyTorch sees a GPU, else cpu; cuda without one is an error."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise UserError("ppo.device: cuda, but PyTorch sees no GPU (this torch build: "
                        f"{torch.__version__}); expected auto or cpu")
    return device


def sweep_iterations(ppo, warm: bool = False, fleet: int | None = None, fleet_spec: int | str | None = None) -> int:
    """The sweep's iterations per policy from scratch (or, ``warm``, per fine-tuning of the train
    stage's policy) at ``fleet`` vehicles, written ``fleet_spec``: ``ppo.sweep.iterations``
    (``warm_iterations``; either may give one per fleet), else the profile's budget.

    ``ppo.iterations`` (the main policies' budget) does not change it, so that the sweep's
    settings are ``ppo.profile`` and ``ppo.sweep`` alone (its params in dvc.yaml).
    """
    given = per_fleet(ppo.sweep.warm_iterations if warm else ppo.sweep.iterations, fleet, fleet_spec)
    if given is not None:
        return given
    own = PROFILES[ppo.profile]["iterations"]
    scratch, fine = per_fleet(SWEEP_FLEET_ITERATIONS.get(ppo.profile, {}), fleet, fleet_spec) \
        or SWEEP_ITERATIONS.get(ppo.profile, (own, max(1, own // 4)))
    return fine if warm else scratch


def resolve_config(ppo, iterations: int | None = None, fleet: int | None = None,
                   fleet_spec: int | str | None = None) -> PPOConfig:
    """The explicit settings of a run: ``ppo.profile`` (its budget for ``fleet``, as written
    ``fleet_spec``: :data:`FLEET_ITERATIONS`), then the section's non-null overrides (``ppo.iterations``
    may give one per fleet), then ``iterations`` (the sweep's budgets) when given, and the device."""
    overrides = ppo.model_dump(include=set(OVERRIDABLE))
    if iterations is None:
        iterations = per_fleet(ppo.iterations, fleet, fleet_spec)
    if iterations is None:
        iterations = per_fleet(FLEET_ITERATIONS.get(ppo.profile, {}), fleet, fleet_spec)
    overrides["iterations"] = iterations
    overrides["device"] = resolve_device(ppo.device)
    return PPOConfig.from_profile(ppo.profile, **overrides)


def spec_from_params(params, fleet: int, alpha: float | None = None, fleet_spec: int | str | None = None) -> EnvSpec:
    s = params.sim
    return EnvSpec(alpha=params.alpha if alpha is None else alpha, neighbors=s.neighbors,
                   dispatch_ratio=s.dispatch_ratio_for(fleet, fleet_spec), rebalance_interval=s.rebalance_interval,
                   horizon_s=s.horizon_s, obs_due_intervals=s.obs_due_intervals,
                   evmt_unit=params.reward.evmt_unit, queue_weights=params.reward.queue_weights,
                   patience_s=s.patience_s, abandon_weight=params.reward.abandon_weight)


def _job_setup(job: dict):
    """The params, settings, scenario and env spec of one job, validated (raises UserError)."""
    import config as params_mod
    from sim.env import Encoding
    from sim.scenario import load_model_dir

    params = params_mod.load(job["params_file"])
    config = resolve_config(params.ppo, job.get("iterations"), job["fleet"], job.get("fleet_spec"))
    scenario = load_model_dir(job["model_dir"], fleet=job["fleet"])
    spec = spec_from_params(params, job["fleet"], job["alpha"], job.get("fleet_spec"))
    scenario.check_horizon(spec.horizon_s)  # a horizon beyond a multi-bin model's span fails here
    # Builds the observation, action and neighbour tables: a k beyond this model's zones fails here.
    Encoding(scenario, spec.alpha, spec.neighbors, spec.dispatch_ratio, spec.obs_due_intervals,
             spec.rebalance_interval, spec.evmt_unit, spec.queue_weights, horizon_s=spec.horizon_s)
    if job.get("init"):  # a warm start's policy: there, and trained on these zones
        load_init(Path(job["init"]), scenario)
    return params, config, scenario, spec


def check_jobs(jobs: list[dict]) -> None:
    """Everything a run needs, checked before any output is touched: params, model, k, writable folders."""
    from common.outputs import prepare_outputs

    for job in jobs:
        _job_setup(job)
        prepare_outputs(job["out"])
        if job.get("live_dir"):
            prepare_outputs(job["live_dir"])


def _train_one(job: dict, _shared=None) -> dict:
    """Train one (fleet, alpha, seed) job in this process; logs with DVCLive when asked.

    The DVCLive log is written into a temporary folder and swapped in whole at
    the end (:func:`common.outputs.atomic_outputs`): a run that fails or is
    killed leaves the previous log as it was; a resumed run rewrites the log
    from the checkpoint's history.
    """
    from common.outputs import atomic_outputs

    params, config, scenario, spec = _job_setup(job)
    out = Path(job["out"])
    seed = int(job["seed"])
    init = load_init(Path(job["init"]), scenario)[1] if job.get("init") else None
    settings, _digest = run_settings(scenario, spec, config, seed, init)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(dumps_json(settings))
    tag = f"fleet {job['fleet']}, alpha {job['alpha']:g}, seed {seed}"
    t0 = time.perf_counter()

    def run(live) -> dict:
        return train(scenario, spec, config, out, seed, init=job.get("init"), live=live,
                     log=lambda m: print(f"{tag}: {m}", file=sys.stderr, flush=True))

    if job.get("live_dir"):
        from dvclive import Live

        with atomic_outputs(job["live_dir"]) as (tmp,):
            live = Live(str(tmp), resume=False, dvcyaml=None, save_dvc_exp=False, report=None)
            live.log_params({"profile": params.ppo.profile, **settings["config"], **settings["spec"],
                             "seed": seed, "fleet": scenario.fleet})
            summary = run(live)
            live.end()
    else:
        summary = run(None)
    summary["wall_s"] = time.perf_counter() - t0
    summary["job"] = {k: job[k] for k in ("fleet", "alpha", "seed")}
    return summary


def run_jobs(jobs: list[dict], ray_params) -> list[dict]:
    """Check every job, then train them as Ray tasks (``ray_params``: the ``ray`` section)."""
    from sim import fanout

    check_jobs(jobs)
    return fanout.run(_train_one, jobs, workers=ray_params.workers, address=ray_params.address)


def main(argv: list[str] | None = None) -> None:
    import config as params_mod
    from common.paths import MODEL_DIR
    from sim import fleets as fleets_mod
    from sim.scenario import load_model_dir

    ap = argparse.ArgumentParser(description="Train PPO rebalancing policies (the DVC stage `train`).")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--model-dir", type=Path, default=MODEL_DIR)
    ap.add_argument("--out", type=Path, default=Path("models/ppo"))
    ap.add_argument("--live-dir", type=Path, default=Path("dvclive/train"))
    ap.add_argument("--fleets", type=fleets_mod.arg, nargs="*", default=None,
                    help="default: eval.fleets (vehicles, or e.g. 1.25x: times the fluid bound)")
    ap.add_argument("--alpha", type=float, default=None, help="default: the top-level alpha")
    args = ap.parse_args(argv)
    params = params_mod.load(args.params)
    sizes = fleets_mod.resolve(list(args.fleets or params.eval.fleets), load_model_dir(args.model_dir),
                               params.sim.horizon_s)
    alpha = params.alpha if args.alpha is None else args.alpha
    jobs = [{"params_file": args.params, "model_dir": str(args.model_dir), "fleet": m, "fleet_spec": spec,
             "alpha": alpha, "seed": seed, "out": str(run_dir(args.out, m, seed)),
             "live_dir": str(run_dir(args.live_dir, m, seed))}
            for spec, m in sizes.items() for seed in seeds.training_seeds(params.seed, params.ppo.seeds)]
    summaries = run_jobs(jobs, params.ray)
    for s in summaries:
        st = s["state"]
        print(f"fleet {s['job']['fleet']}, seed {s['job']['seed']}: {st['iteration']} iterations, {st['decisions']:,} decisions in "
              f"{st['elapsed_s']:.0f} s ({st['decisions'] / max(st['elapsed_s'], 1e-9):.0f} decisions/s); "
              f"kept iteration {st['best_iteration']}; first beat MaxWeight on validation at "
              f"{st['first_beat_s'] if st['first_beat_s'] is None else round(st['first_beat_s'])} s", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
